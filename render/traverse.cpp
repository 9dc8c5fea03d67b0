#include "render/traverse.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <type_traits>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#include <immintrin.h>
#endif

#include "core/simd.h"

#include "render/dda.h"
#include "render/field.h"
#include "render/index_ray.h"
#include "render/shell.h"

namespace isocast {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr int kMaxRefine = 64;  // bisections never needed past double precision

int sign_of(double g) { return (g > 0) - (g < 0); }

// Trilinear coefficients of one cell: F = k0 + kx x + ky y + kz z + kxy xy
// + kxz xz + kyz yz + kxyz xyz in local coordinates x, y, z in [0, 1]
// (eq. 2.3: cubic along a general line), iso already subtracted.
struct CellPoly {
  double k0, kx, ky, kz, kxy, kxz, kyz, kxyz;

  double eval(double x, double y, double z) const {
    return k0 + x * (kx + y * kxy + z * (kxz + y * kxyz)) + y * (ky + z * kyz) + z * kz;
  }
};

// The side a bisection's midpoint takes, chosen without a branch: right
// ((g < 0) == neg, the midpoint replaces the low end) as SSE2 masks that
// stay in the vector registers (the same bits as the branch).
struct Choice {
#if defined(__SSE2__)
  __m128d mask;
  Choice(double g, bool neg)
      : mask(_mm_xor_pd(_mm_cmpnlt_sd(_mm_set_sd(g), _mm_setzero_pd()),
                        neg ? _mm_castsi128_pd(_mm_set1_epi64x(-1)) : _mm_setzero_pd())) {}
  double pick(double a, double b) const {
    return _mm_cvtsd_f64(_mm_or_pd(_mm_and_pd(mask, _mm_set_sd(a)), _mm_andnot_pd(mask, _mm_set_sd(b))));
  }
#else
  bool c;
  Choice(double g, bool neg) : c((g < 0) == neg) {}
  double pick(double a, double b) const { return c ? a : b; }
#endif
};

// The cell's trilinear polynomial along a ray, a cubic in s = t - t0 from
// the local point (x0, y0, z0) at t0 with direction b (Bosma 2000, eq. 2.3):
// F(s) - iso = k0 + k1 s + k2 s^2 + k3 s^3.
// The hit at t on the index ray a + t b.
inline void hit_on_ray(const double a[3], const double b[3], double t, Hit* hit) {
  hit->t = t;
  hit->index = {a[0] + t * b[0], a[1] + t * b[1], a[2] + t * b[2]};
}

struct RayCubic {
  double k0 = 0, k1 = 0, k2 = 0, k3 = 0;
  RayCubic() = default;
  RayCubic(const CellPoly& p, double x0, double y0, double z0, const double b[3]) {
    const double bx = b[0], by = b[1], bz = b[2];
    k3 = p.kxyz * bx * by * bz;
    k2 = p.kxy * bx * by + p.kxz * bx * bz + p.kyz * by * bz + p.kxyz * (x0 * by * bz + y0 * bx * bz + z0 * bx * by);
    k1 = p.kx * bx + p.ky * by + p.kz * bz + p.kxy * (x0 * by + y0 * bx) + p.kxz * (x0 * bz + z0 * bx) +
         p.kyz * (y0 * bz + z0 * by) + p.kxyz * (x0 * y0 * bz + x0 * z0 * by + y0 * z0 * bx);
    k0 = p.eval(x0, y0, z0);
  }
  double eval(double s) const { return ((k3 * s + k2) * s + k1) * s + k0; }  // Horner
};

// The signed-sample state machine of the sign rule (traverse.h).
enum class Feed { None, Bracket, Zero };

struct SignState {
  int last_sign = 0;  // sign of the last non-zero sample, 0 before any
  bool zero_pending = false;
  double zero_t = 0;  // first sample equal to iso after the last non-zero one

  // fresh: the sample does not follow the previous one inside one cell, so a
  // sign change against it cannot be refined (it is taken as a new start).
  Feed feed(double t, double g, bool fresh = false) {
    const int s = sign_of(g);
    if (s == 0) {
      if (last_sign != 0 && !zero_pending) {
        zero_pending = true;
        zero_t = t;
      }
      return Feed::None;
    }
    Feed out = Feed::None;
    if (last_sign != 0 && s != last_sign) {
      if (zero_pending) return Feed::Zero;
      if (!fresh) return Feed::Bracket;
    }
    last_sign = s;
    zero_pending = false;
    return out;
  }
};

// The trilinear sampler: a cell's eight corners as polynomial coefficients,
// evaluated without a call per sample; T the grid's sample type.
template <class T>
class TrilinearSampler {
 public:
  using Cell = CellPoly;
  TrilinearSampler(const Grid& grid, double iso) : grid_(grid), v_(grid.samples<T>()), iso_(iso) {
    // Corner offsets; a one-sample axis repeats its sample (clamp to edge).
    off_[0] = grid.nx > 1 ? 1 : 0;
    off_[1] = grid.ny > 1 ? grid.nx : 0;
    off_[2] = grid.nz > 1 ? static_cast<std::int64_t>(grid.nx) * grid.ny : 0;
  }
  // The cell's eight corners: 000, 100, 010, 110, 001, 101, 011, 111 (i fastest).
  [[gnu::always_inline]] void corners(const int c[3], float cv[8]) const {
    const T* v = v_ + grid_.index(c[0], c[1], c[2]);
    cv[0] = static_cast<float>(v[0]);
    cv[1] = static_cast<float>(v[off_[0]]);
    cv[2] = static_cast<float>(v[off_[1]]);
    cv[3] = static_cast<float>(v[off_[0] + off_[1]]);
    cv[4] = static_cast<float>(v[off_[2]]);
    cv[5] = static_cast<float>(v[off_[0] + off_[2]]);
    cv[6] = static_cast<float>(v[off_[1] + off_[2]]);
    cv[7] = static_cast<float>(v[off_[0] + off_[1] + off_[2]]);
  }
  CellPoly load(const int c[3]) const {
    float cv[8];
    corners(c, cv);
    return load(cv);
  }
  CellPoly load(const float cv[8]) const {
    const double c000 = cv[0], c100 = cv[1], c010 = cv[2], c110 = cv[3];
    const double c001 = cv[4], c101 = cv[5], c011 = cv[6], c111 = cv[7];
    CellPoly p;
    p.k0 = c000 - iso_;
    p.kx = c100 - c000;
    p.ky = c010 - c000;
    p.kz = c001 - c000;
    p.kxy = c110 - c100 - c010 + c000;
    p.kxz = c101 - c100 - c001 + c000;
    p.kyz = c011 - c010 - c001 + c000;
    p.kxyz = c111 - c110 - c101 - c011 + c100 + c010 + c001 - c000;
    return p;
  }
  double eval(const CellPoly& p, const double f[3]) const { return p.eval(f[0], f[1], f[2]); }
  // The same point from the eight corners (cv, as corners() writes them):
  // seven lerps, x then y then z, without the polynomial.
  double eval(const float cv[8], const double f[3]) const {
    const double v0 = cv[0], v1 = cv[1], v2 = cv[2], v3 = cv[3], v4 = cv[4], v5 = cv[5], v6 = cv[6], v7 = cv[7];
    const double x00 = v0 + f[0] * (v1 - v0), x10 = v2 + f[0] * (v3 - v2);
    const double x01 = v4 + f[0] * (v5 - v4), x11 = v6 + f[0] * (v7 - v6);
    const double y0 = x00 + f[1] * (x10 - x00), y1 = x01 + f[1] * (x11 - x01);
    return (y0 + f[2] * (y1 - y0)) - iso_;
  }
  // The range of the cell's eight corners (NaN corners ignored, as the
  // shell's thresholds ignore them): the shell's trilinear cell bound, the
  // least and greatest non-NaN corner (+inf, -inf when every corner is
  // NaN). Each step is acc = x < acc ? x : acc (x > acc for the top), which
  // keeps acc when x is NaN and never makes acc NaN; the values are those
  // of any scan order (only the sign of a zero may differ, which no
  // comparison with an iso-value sees). SSE2 (baseline x86-64): minps and
  // maxps compute exactly that step, four lanes at a time.
  static constexpr bool kHasBounds = true;
  static void bounds(const float cv[8], float* lo, float* hi) {
#if defined(__SSE2__)
    // Built from the scalars (corners() just wrote them), not reloaded as
    // vectors: a vector load of fresh scalar stores stalls store forwarding.
    const __m128 a = _mm_setr_ps(cv[0], cv[1], cv[2], cv[3]), b = _mm_setr_ps(cv[4], cv[5], cv[6], cv[7]);
    __m128 l = _mm_min_ps(b, _mm_min_ps(a, _mm_set1_ps(std::numeric_limits<float>::infinity())));
    __m128 h = _mm_max_ps(b, _mm_max_ps(a, _mm_set1_ps(-std::numeric_limits<float>::infinity())));
    l = _mm_min_ps(_mm_movehl_ps(l, l), l);
    h = _mm_max_ps(_mm_movehl_ps(h, h), h);
    l = _mm_min_ss(_mm_shuffle_ps(l, l, 1), l);
    h = _mm_max_ss(_mm_shuffle_ps(h, h, 1), h);
    *lo = _mm_cvtss_f32(l);
    *hi = _mm_cvtss_f32(h);
#else
    float l = std::numeric_limits<float>::infinity(), h = -l;
    for (int d = 0; d < 8; ++d) {
      const float x = cv[d];
      l = x < l ? x : l;
      h = x > h ? x : h;
    }
    *lo = l;
    *hi = h;
#endif
  }

 private:
  const Grid& grid_;
  const T* v_;
  double iso_;
  std::int64_t off_[3];
};

// Any other filter: the Field evaluated at the point (a virtual filter call
// per tap, so slower; the shell keeps the number of samples small).
class FieldSampler {
 public:
  struct Cell {
    int c[3];
  };
  FieldSampler(const Field& field, double iso) : field_(field), iso_(iso) {}
  Cell load(const int c[3]) const { return {{c[0], c[1], c[2]}}; }
  double eval(const Cell& cell, const double f[3]) const {
    return field_.value({cell.c[0] + f[0], cell.c[1] + f[1], cell.c[2] + f[2]}) - iso_;
  }
  static constexpr bool kHasBounds = false;  // no corners(), bounds() or load(corners)

 private:
  const Field& field_;
  double iso_;
};

// Everything one traversal needs, set up once per ray.
template <class Sampler>
class Walk {
 public:
  using Cell = typename Sampler::Cell;
  Walk(const Grid& grid, const TraversalOptions& opt, const ShellSkip* skip, const Sampler& sampler,
       RayCounters* counters)
      : grid_(grid), opt_(opt), sampler_(sampler), counters_(counters) {
    set_cells(grid);
    const Shell* shell = skip ? &skip->shell() : nullptr;
    if (shell && fits(*shell)) {
      shell_ = shell;
      skip_ = skip;
    }
  }
  // Skipping with a range tree; cells: an optional shell for the per-cell test.
  Walk(const Grid& grid, const TraversalOptions& opt, const RangeSkip& range, const Shell* cells,
       const Sampler& sampler, RayCounters* counters)
      : grid_(grid), opt_(opt), sampler_(sampler), counters_(counters) {
    set_cells(grid);
    const RangeTree& tree = range.tree();
    if (!tree.usable() || tree.cells(0) != n_[0] - 1 || tree.cells(1) != n_[1] - 1 || tree.cells(2) != n_[2] - 1)
      return;
    range_ = &range;
    if (cells && fits(*cells)) shell_ = cells;
    corner_test_ = !shell_ && Sampler::kHasBounds;
    // The corner test from the skip's cell masks, when made for this grid.
    masked_ = corner_test_ && range.mask_grid() == &grid;
  }

  bool run(const IndexRay& r, double t0, double t1, Hit* hit) {
    if constexpr (Sampler::kHasBounds)
      if (masked_) return walk_cells<true>(r, t0, t1, hit);
    return walk_cells<false>(r, t0, t1, hit);
  }
  // No kept brick of the range tree before t (Traverser::first_hit's t_lead).
  Walk& lead(double t) {
    lead_ = t;
    return *this;
  }
  // Leave a trilinear crossing's bisection to Traverser::refine (Bracket).
  Walk& defer(Bracket* b) {
    defer_ = b;
    return *this;
  }

 private:
  void set_cells(const Grid& grid) {
    n_[0] = grid.nx;
    n_[1] = grid.ny;
    n_[2] = grid.nz;
    for (int ax = 0; ax < 3; ++ax) cells_[ax] = std::max(n_[ax] - 1, 1);
  }
  bool fits(const Shell& shell) const {
    return shell.cells_x() == cells_[0] && shell.cells_y() == cells_[1] && shell.cells_z() == cells_[2] &&
           n_[0] > 1 && n_[1] > 1 && n_[2] > 1;
  }
  // The DDA over the cells; Masked: masked_, known when compiled (the
  // frame's trilinear walk, specialised: no mode tests per step).
  template <bool Masked>
  bool walk_cells(const IndexRay& r, double t0, double t1, Hit* hit);
  // Whether cell c may hold a crossing (the shell's per-cell test). The
  // trilinear corner test leaves the corners it read in cv (*read true) for
  // the cell's polynomial.
  // Masked: bit is the cell's place in its brick (mask_bit()).
  template <bool Masked>
  bool cell_kept(const int c[3], unsigned bit, float cv[8], bool* read) const {
    if constexpr (Masked) {
      if (!((mask_ >> bit) & 1)) return false;
      sampler_.corners(c, cv);
      *read = true;
      return true;
    }
    if (shell_) return shell_->contains(c[0], c[1], c[2]);
    if constexpr (Sampler::kHasBounds) {
      if (corner_test_) {
        sampler_.corners(c, cv);
        *read = true;
        float lo, hi;
        Sampler::bounds(cv, &lo, &hi);
        return range_->crosses(lo, hi);
      }
    }
    return true;
  }
  bool skipping() const { return skip_ || range_; }
  // Cells are >= 0: the cell's place in its brick from the low bits.
  static unsigned mask_bit(const int c[3]) {
    return (static_cast<unsigned>(c[0]) & 3u) | (static_cast<unsigned>(c[1]) & 3u) << 2 |
           (static_cast<unsigned>(c[2]) & 3u) << 4;
  }
  // Local coordinate on one axis at t, clamped into the cell.
  // (std::clamp's v < lo ? lo : hi < v ? hi : v as max then min: the same
  // value, NaN and -0 included, in two instructions without branches.)
  double local(const IndexRay& r, int ax, double t, const int c[3]) const {
    return std::min(std::max(r.a[ax] + t * r.b[ax] - c[ax], 0.0), 1.0);
  }
  // The point at t in cell c's local coordinates; face_axis >= 0 puts it
  // exactly on the exit face (a bilinear interpolation on the face, section 5.2).
  void coords(const IndexRay& r, double t, const int c[3], int face_axis, double f[3]) const {
    for (int ax = 0; ax < 3; ++ax) f[ax] = ax == face_axis ? (r.b[ax] > 0 ? 1.0 : 0.0) : local(r, ax, t, c);
  }
  // F - iso at t inside cell c, from its polynomial or (trilinear) from its corners.
  double sample(const Cell& p, const IndexRay& r, double t, const int c[3], int face_axis) const {
    double f[3];
    coords(r, t, c, face_axis, f);
    return sampler_.eval(p, f);
  }
  double corner_sample(const float cv[8], const IndexRay& r, double t, const int c[3], int face_axis) const {
    double f[3];
    coords(r, t, c, face_axis, f);
    if constexpr (Sampler::kHasBounds) return sampler_.eval(cv, f);
    return 0;  // not reached: only the trilinear walk reads corners
  }
  // Bisection then one regula-falsi step (eq. 5.1, 5.2, 7.5) on a bracket
  // inside one cell.
  double refine(const Cell& p, const IndexRay& r, const int c[3], double ta, double ga,
                double tb, double gb) const;
  // Exact mode: the extrema of the cubic along the ray inside (t_in, t_out).
  int extrema(const CellPoly& p, const IndexRay& r, const int c[3], double t_in, double t_out,
              double out[2]) const;
  // The range tree's brick holding cell c (cells are >= 0: shifts, not
  // signed divisions).
  std::size_t brick_of(const int c[3]) const {
    static_assert(RangeTree::kBrick == 4);
    return range_->brick_index(static_cast<unsigned>(c[0]) >> 2, static_cast<unsigned>(c[1]) >> 2,
                               static_cast<unsigned>(c[2]) >> 2);
  }
  // The shell's macro-cell holding c has no shell cell.
  bool macro_empty(const int c[3]) const {
    constexpr int K = Shell::kMacro;
    return !shell_->macro_occupied(c[0] / K, c[1] / K, c[2] / K);
  }
  // The face of macro-cell m the ray leaves it by, along one axis.
  double macro_exit(const IndexRay& r, int ax, int m, int step) const {
    if (step == 0) return kInf;
    const int bound = step > 0 ? std::min((m + 1) * Shell::kMacro, cells_[ax]) : m * Shell::kMacro;
    return (bound - r.a[ax]) * r.inv[ax];
  }
  bool skip_macros(const IndexRay& r, const int step[3], double t_end, int c[3], double* t_in);
  bool skip_nodes(const IndexRay& r, const int step[3], double t_end, unsigned level, int c[3], double* t_in,
                  std::size_t* brick);
  // Counters at the end of a ray: every cell the DDA passed from start to
  // c_end was either visited or skipped (one axis changes per DDA step).
  void count_skipped(const int c_start[3], const int c_end[3], std::int64_t visited) const {
    counters_->cells_visited += visited;
    counters_->cells_skipped += dda::cells_crossed(c_start, c_end) - visited;
  }
  // The trilinear field along the ray inside cell c, in s = t - t0.
  static RayCubic ray_cubic(const CellPoly& p, const IndexRay& r, const int c[3], double t0) {
    return RayCubic(p, r.a[0] + t0 * r.b[0] - c[0], r.a[1] + t0 * r.b[1] - c[1], r.a[2] + t0 * r.b[2] - c[2], r.b);
  }
  // The bracket [ta, tb] into defer_ instead of refine().
  void leave(const CellPoly& p, const IndexRay& r, const int c[3], double ta, double ga, double tb, double gb) {
    const RayCubic q = ray_cubic(p, r, c, ta);
    Bracket& b = *defer_;
    b.pending = true;
    b.k[0] = q.k0;
    b.k[1] = q.k1;
    b.k[2] = q.k2;
    b.k[3] = q.k3;
    b.t0 = ta;
    b.ta = ta;
    b.ga = ga;
    b.tb = tb;
    b.gb = gb;
    for (int ax = 0; ax < 3; ++ax) {
      b.a[ax] = r.a[ax];
      b.b[ax] = r.b[ax];
    }
  }
  void finish(const IndexRay& r, double t, Hit* hit) const { hit_on_ray(r.a, r.b, t, hit); }

  const Grid& grid_;
  const TraversalOptions& opt_;
  const Shell* shell_ = nullptr;
  const ShellSkip* skip_ = nullptr;
  const RangeSkip* range_ = nullptr;
  bool corner_test_ = false;
  bool masked_ = false;
  std::uint64_t mask_ = 0;  // masked_: the cell mask of the brick the walk is in
  double lead_ = -kInf;
  Bracket* defer_ = nullptr;
  const Sampler& sampler_;
  RayCounters* counters_;
  int n_[3], cells_[3];
};

// The stop rule of the bisection: a fixed count, or until the bracket is
// shorter than epsilon (eq. 7.5).
inline bool bisect_more(const Accuracy& acc, int done, double ta, double tb) {
  return done < kMaxRefine && (acc.bisections >= 0 ? done < acc.bisections : (tb - ta) >= acc.epsilon_mm);
}

// Regula falsi after the bisection (eq. 5.1, 5.2): f = (iso - D1) / (D2 - D1), depth = k1 + (k2 - k1) f.
inline double falsi(double ta, double ga, double tb, double gb) { return ta + (tb - ta) * (ga / (ga - gb)); }

// The trilinear bisection of [ta, tb] on the cell's cubic along the ray
// (in s = t - t0), then regula falsi; *done: the bisections made.
double bisect_cubic(const RayCubic& cubic, double t0, double ta, double ga, double tb, double gb, const Accuracy& acc,
                    int* done_out) {
  int done = 0;
  // The side of ta keeps its sign, so a midpoint of that sign moves ta,
  // another tb. Two levels at a time: the next level's two possible
  // midpoints depend only on this bracket, so their cubics are evaluated
  // beside this level's instead of after it (one level waited ~33 cycles
  // for the last). The choices are masks, not branches: as likely one way
  // as the other, a mispredicted branch cost more than the cubic. The
  // same midpoints, values, choices and stops as one level at a time.
  const bool neg_a = ga < 0;
  auto take = [&](const Choice& right, double tm, double gm) {  // the midpoint replaces one end
    ta = right.pick(tm, ta);
    ga = right.pick(gm, ga);
    tb = right.pick(tb, tm);
    gb = right.pick(gb, gm);
  };
  while (bisect_more(acc, done, ta, tb)) {
    const double tm = 0.5 * (ta + tb);
    const double tl = 0.5 * (ta + tm), tr = 0.5 * (tm + tb);
    const double gm = cubic.eval(tm - t0), gl = cubic.eval(tl - t0), gr = cubic.eval(tr - t0);
    ++done;
    if (gm == 0) {
      *done_out = done;
      return tm;
    }
    const Choice right(gm, neg_a);
    take(right, tm, gm);
    if (!bisect_more(acc, done, ta, tb)) break;
    const double tn = right.pick(tr, tl), gn = right.pick(gr, gl);
    ++done;
    if (gn == 0) {
      *done_out = done;
      return tn;
    }
    take(Choice(gn, neg_a), tn, gn);
  }
  *done_out = done;
  return falsi(ta, ga, tb, gb);
}

template <class Sampler>
double Walk<Sampler>::refine(const Cell& p, const IndexRay& r, const int c[3], double ta,
                             double ga, double tb, double gb) const {
  const Accuracy& acc = opt_.accuracy;
  int done = 0;
  if constexpr (std::is_same_v<Cell, CellPoly>) {
    // Trilinear: the midpoints from the cell's cubic along the ray, set up
    // once at the bracket's start (a Horner step per bisection instead of the
    // local point and the trilinear polynomial; the same F to rounding).
    const double t = bisect_cubic(ray_cubic(p, r, c, ta), ta, ta, ga, tb, gb, acc, &done);
    counters_->bisections += done;
    return t;
  }
  while (bisect_more(acc, done, ta, tb)) {
    const double tm = 0.5 * (ta + tb);
    const double gm = sample(p, r, tm, c, -1);
    ++done;
    if (gm == 0) {
      counters_->bisections += done;
      return tm;
    }
    if ((gm < 0) == (ga < 0)) {
      ta = tm;
      ga = gm;
    } else {
      tb = tm;
      gb = gm;
    }
  }
  counters_->bisections += done;
  return falsi(ta, ga, tb, gb);
}

template <class Sampler>
int Walk<Sampler>::extrema(const CellPoly& p, const IndexRay& r, const int c[3], double t_in,
                           double t_out, double out[2]) const {
  // Cubic along the ray in s = t - t_in: x = x0 + bx s, ... (eq. 2.3).
  const RayCubic q(p, local(r, 0, t_in, c), local(r, 1, t_in, c), local(r, 2, t_in, c), r.b);
  // Derivative 3 k3 s^2 + 2 k2 s + k1 = 0 (a quadratic), solved stably.
  const double qa = 3 * q.k3, qb = 2 * q.k2, qc = q.k1;
  double roots[2];
  int nr = 0;
  const double scale = std::abs(qa) + std::abs(qb) + std::abs(qc);
  if (!(scale > 0)) return 0;
  if (std::abs(qa) <= 1e-14 * scale) {
    if (std::abs(qb) > 1e-14 * scale) roots[nr++] = -qc / qb;
  } else {
    const double disc = qb * qb - 4 * qa * qc;
    if (disc >= 0) {
      const double q = -0.5 * (qb + std::copysign(std::sqrt(disc), qb));
      if (q != 0) roots[nr++] = q / qa;
      roots[nr++] = q != 0 ? qc / q : -qb / (2 * qa);
    }
  }
  const double len = t_out - t_in;
  int k = 0;
  for (int i = 0; i < nr; ++i)
    if (roots[i] > 0 && roots[i] < len) out[k++] = t_in + roots[i];
  if (k == 2 && out[0] > out[1]) std::swap(out[0], out[1]);
  return k;
}

// Empty-space skipping over macro-cells (ch. 8.1): from an empty macro-cell
// m at chessboard distance d from any occupied one, every macro-cell within
// d - 1 of m is empty, so the ray jumps to where it leaves that cube. False
// when the ray ends first; on true, c is the first cell of the occupied
// macro-cell the ray enters and t_in where it does.
template <class Sampler>
bool Walk<Sampler>::skip_macros(const IndexRay& r, const int step[3], double t_end, int c[3],
                                double* t_in) {
  constexpr int K = Shell::kMacro;
  const int macros[3] = {shell_->macro_x(), shell_->macro_y(), shell_->macro_z()};
  int m[3] = {c[0] / K, c[1] / K, c[2] / K};
  for (;;) {
    const int d = skip_->distance(m[0], m[1], m[2]);
    if (d == 0) break;
    // Leave the cube of empty macro-cells [m - (d-1), m + (d-1)].
    int axis = -1;
    double t = kInf;
    for (int ax = 0; ax < 3; ++ax) {
      if (step[ax] == 0) continue;
      const int bound = step[ax] > 0 ? std::min((m[ax] + d) * K, cells_[ax]) : (m[ax] - d + 1) * K;
      const double ta = (bound - r.a[ax]) * r.inv[ax];
      if (ta < t) {
        t = ta;
        axis = ax;
      }
    }
    if (axis < 0 || t >= t_end) return false;
    // The macro-cell past the exit face; on the other axes where the ray is.
    for (int ax = 0; ax < 3; ++ax) {
      if (ax == axis) continue;
      const int mp = dda::cell_at(r, ax, t, false, 0, cells_[ax] - 1) / K;
      m[ax] = std::clamp(mp, std::max(m[ax] - d + 1, 0), std::min(m[ax] + d - 1, macros[ax] - 1));
    }
    m[axis] += step[axis] > 0 ? d : -d;
    if (m[axis] < 0 || m[axis] >= macros[axis]) return false;
    *t_in = std::max(*t_in, t);
    // Enter it: its face cell on the stepped axis, the cell at t on the others.
    for (int ax = 0; ax < 3; ++ax) {
      const int lo = m[ax] * K, hi = std::min(lo + K, cells_[ax]) - 1;
      if (ax == axis) c[ax] = step[ax] > 0 ? lo : hi;
      else c[ax] = dda::cell_at(r, ax, t, false, lo, hi);
    }
  }
  return true;
}

// Hierarchical empty-space skipping over the range tree (a hierarchical
// DDA, as NanoVDB's and Open VKL's value-range iterators): from an empty
// brick (its skip level `level`), climb to the largest node around it that
// is empty for the iso-values and leave that node's box in one step. False
// when the ray ends first; on true, c is the first cell of the kept brick
// the ray enters, *brick its index and t_in where it does.
template <class Sampler>
bool Walk<Sampler>::skip_nodes(const IndexRay& r, const int step[3], double t_end, unsigned level, int c[3],
                               double* t_in, std::size_t* brick) {
  static_assert(RangeTree::kBrick == 4);
  // The node n at `level` holding the ray, and per axis the t where the ray
  // leaves it (+inf: never), as dda::leave_box computes them.
  int n[3];
  double t_exit[3];
  auto node_at = [&](const int cell[3]) {
    for (int ax = 0; ax < 3; ++ax) n[ax] = static_cast<int>(static_cast<unsigned>(cell[ax]) >> (level + 2));
  };
  auto exit_t = [&](int ax) {
    if (step[ax] == 0) return kInf;
    const int lo = n[ax] << (level + 2);
    return ((step[ax] > 0 ? std::min(lo + (RangeTree::kBrick << level), cells_[ax]) : lo) - r.a[ax]) * r.inv[ax];
  };
  node_at(c);
  for (int ax = 0; ax < 3; ++ax) t_exit[ax] = exit_t(ax);
  for (;;) {
    // Leave the empty node by its nearest face (ties to the lower axis).
    int axis = -1;
    double t = kInf;
    for (int ax = 0; ax < 3; ++ax)
      if (t_exit[ax] < t) {
        t = t_exit[ax];
        axis = ax;
      }
    if (axis < 0 || t >= t_end) return false;
    // Across the face on axis a, one copy per axis (walk_cells' step_on):
    // 0 the ray ends, 1 it enters a kept brick, 2 it goes on.
    auto cross = [&](auto axis_constant) {
      constexpr int a = decltype(axis_constant)::value;
      const int lo = n[a] << (level + 2);
      const int next = step[a] > 0 ? std::min(lo + (RangeTree::kBrick << level), cells_[a]) : lo - 1;
      if (next < 0 || next >= cells_[a]) return 0;
      *t_in = std::max(*t_in, t);
      n[a] += step[a];
      // The node past the face: empty at this level, its climb (the same as
      // any brick's inside it) says how far up the empty space reaches, with
      // no cell computed; occupied, the cell where the ray enters it.
      const std::uint8_t climb = range_->climb(level, n[0], n[1], n[2]);
      if (climb == RangeSkip::kKept) {
        for (int ax = 0; ax < 3; ++ax) {
          if (ax == a) {
            c[ax] = next;
            continue;
          }
          const int row = n[ax] << (level + 2);
          c[ax] = dda::cell_at(r, ax, t, false, row, std::min(row + (RangeTree::kBrick << level), cells_[ax]) - 1);
        }
        *brick = brick_of(c);
        level = range_->skip_level_at(*brick);
        if (level == RangeSkip::kKept) return 1;
        node_at(c);
        for (int ax = 0; ax < 3; ++ax) t_exit[ax] = exit_t(ax);
      } else if (climb != level) {
        for (int ax = 0; ax < 3; ++ax) n[ax] >>= climb - level;
        level = climb;
        for (int ax = 0; ax < 3; ++ax) t_exit[ax] = exit_t(ax);
      } else {
        t_exit[a] = exit_t(a);
      }
      return 2;
    };
    const int went = axis == 0   ? cross(std::integral_constant<int, 0>{})
                     : axis == 1 ? cross(std::integral_constant<int, 1>{})
                                 : cross(std::integral_constant<int, 2>{});
    if (went != 2) return went == 1;
  }
}

template <class Sampler>
template <bool Masked>
bool Walk<Sampler>::walk_cells(const IndexRay& r, double t_start, double t_end, Hit* hit) {
  // Set up the 3D DDA: the start cell (direction-aware floor, clamped) and
  // the cell steps.
  int c[3], step[3];
  dda::steps(r, step);
  for (int ax = 0; ax < 3; ++ax) c[ax] = dda::cell_at(r, ax, t_start, false, 0, cells_[ax] - 1);
  const int c_start[3] = {c[0], c[1], c[2]};
  // Enter the cell at t further along (never behind the start cell: rounding
  // at a face): after the occupied-box clip and at a coverage start depth.
  auto enter_at = [&](double t) {
    for (int ax = 0; ax < 3; ++ax) {
      c[ax] = dda::cell_at(r, ax, t, false, 0, cells_[ax] - 1);
      if (step[ax] > 0) c[ax] = std::max(c[ax], c_start[ax]);
      if (step[ax] < 0) c[ax] = std::min(c[ax], c_start[ax]);
    }
  };
  std::int64_t visited = 0;
  // The end of the ray: count what was skipped, report the hit if any.
  auto end_at_cell = [&](const int* ce) { count_skipped(c_start, ce, visited); };
  const double t_box_end = t_end;
  auto end_of_ray = [&]() {
    int ce[3];
    dda::end_cell(r, t_box_end, step, c_start, cells_, ce);
    end_at_cell(ce);
    return false;
  };
  // Skip empty space before and after the occupied box of the shell.
  if (skipping()) {
    const bool empty = skip_ ? skip_->empty() : range_->empty();
    const double* box_lo = skip_ ? skip_->lo() : range_->lo();
    const double* box_hi = skip_ ? skip_->hi() : range_->hi();
    if (empty) return end_of_ray();
    double lo = t_start, hi = t_end;
    for (int ax = 0; ax < 3; ++ax) {
      if (r.b[ax] == 0) {
        if (r.a[ax] < box_lo[ax] || r.a[ax] > box_hi[ax]) return end_of_ray();
        continue;
      }
      double ta = (box_lo[ax] - r.a[ax]) * r.inv[ax], tb = (box_hi[ax] - r.a[ax]) * r.inv[ax];
      if (ta > tb) std::swap(ta, tb);
      lo = std::max(lo, ta);
      hi = std::min(hi, tb);
    }
    if (lo > hi) return end_of_ray();
    if (lo > t_start) {
      t_start = lo;
      enter_at(t_start);
    }
    t_end = hi;
  }
  SignState sign;
  auto hit_at = [&](double t) {
    end_at_cell(c);
    finish(r, t, hit);
    return true;
  };
  // Sample the start so the sign of a skipped region is known.
  double g_in = 0;
  bool have_in = true;
  double t_in = t_start;
  const int c_first[3] = {c[0], c[1], c[2]};
  const double t_first = t_start;
  auto sample_start = [&] {
    g_in = sample(sampler_.load(c_first), r, t_first, c_first, -1);
    ++counters_->samples;
    sign.feed(t_first, g_in, true);
  };
  // A start depth from the frame's coverage: no kept brick before lead_, so
  // the walk would only skip up to there; it enters the cell there instead,
  // as a skip does. The start sample then matters only by its sign, and
  // only if the first sample past the lead is on the iso-value (a later
  // sign change against it is a zero hit); any other first sample is fed
  // as a fresh start, which a sign change does not refine. So it is taken
  // only then (start_waits): the same hits, and no read of the start cell,
  // which lies in cold memory, for most rays.
  bool start_waits = false;
  if (range_ && lead_ > t_start) {
    if (lead_ >= t_end) return end_of_ray();
    enter_at(lead_);
    t_in = lead_;
    have_in = false;
    start_waits = true;
  } else {
    sample_start();
  }
  // Before the first sample past the lead is fed: the start sample, if that
  // one is on the iso-value (sign 0; NaN too).
  auto settle_start = [&](double g) {
    start_waits = false;
    if (sign_of(g) != 0) return;
    const double g_first = g_in;
    sample_start();
    g_in = g_first;
  };

  // Per axis, t of the next cell face the ray crosses (+inf: never), kept
  // between DDA steps: a step changes one axis' cell, a skip all three.
  double t_face[3];
  // Per axis: the next face's index is c + face_off; the face a step
  // crosses is a brick (macro-cell) face when c + unit_off is a multiple
  // of the brick edge; the DDA steps no further than cell last.
  int face_off[3], unit_off[3], last[3];
  for (int ax = 0; ax < 3; ++ax) {
    face_off[ax] = step[ax] > 0 ? 1 : 0;
    unit_off[ax] = 1 - face_off[ax];
    last[ax] = step[ax] > 0 ? cells_[ax] - 1 : 0;
  }
  auto face_at = [&](int ax) { return step[ax] == 0 ? kInf : ((c[ax] + face_off[ax]) - r.a[ax]) * r.inv[ax]; };
  for (int ax = 0; ax < 3; ++ax) t_face[ax] = face_at(ax);
  // The empty-space test is needed only where the ray enters a brick
  // (macro-cell): at the start and after a step across a brick face.
  // Both powers of two, and the face index below is >= 0: a mask, no division.
  static_assert((RangeTree::kBrick & (RangeTree::kBrick - 1)) == 0 && (Shell::kMacro & (Shell::kMacro - 1)) == 0);
  const unsigned unit_mask = (Masked || range_ ? RangeTree::kBrick : Shell::kMacro) - 1u;
  bool new_brick = true;
  // Masked: the cell's bit in its brick's mask, moved by a step inside the brick.
  unsigned bit = 0;
  [[maybe_unused]] unsigned bit_step[3];
  for (int ax = 0; ax < 3; ++ax) bit_step[ax] = static_cast<unsigned>(step[ax]) << (2 * ax);

  for (;;) {
    // Skip empty space: whole bricks (macro-cells) without kept cells.
    if (new_brick && (Masked || skipping())) {
      if (Masked || range_) {
        std::size_t brick = brick_of(c);
        const unsigned level = range_->skip_level_at(brick);
        if (level != RangeSkip::kKept) {
          if (!skip_nodes(r, step, t_end, level, c, &t_in, &brick)) return end_of_ray();
          have_in = false;
          for (int ax = 0; ax < 3; ++ax) t_face[ax] = face_at(ax);
        }
        if (Masked) {
          mask_ = range_->cell_mask(brick, static_cast<int>(static_cast<unsigned>(c[0]) >> 2),
                                    static_cast<int>(static_cast<unsigned>(c[1]) >> 2),
                                    static_cast<int>(static_cast<unsigned>(c[2]) >> 2));
          bit = mask_bit(c);
        }
      } else if (macro_empty(c)) {
        if (!skip_macros(r, step, t_end, c, &t_in)) return end_of_ray();
        have_in = false;
        for (int ax = 0; ax < 3; ++ax) t_face[ax] = face_at(ax);
      }
    }
    // Exit of this cell: the nearest next cell face (DDA step), ties to the
    // lower axis; none before t_end: the ray ends in this cell.
    int axis = -1;
    double t_out = t_end;
    for (int ax = 0; ax < 3; ++ax) {
      if (t_face[ax] < t_out) {
        t_out = t_face[ax];
        axis = ax;
      }
    }
    t_out = std::max(t_out, t_in);
    float cv[8];
    bool have_corners = false;
    if (!cell_kept<Masked>(c, bit, cv, &have_corners)) {
      // Skip a cell outside the shell: no iso crossing inside it.
      have_in = false;
    } else if (Masked && !opt_.exact) {
      // The trilinear walk: both samples from the corners the mask test
      // read, the cell's polynomial made only for a bracket's refinement.
      ++visited;
      if (!have_in) {
        g_in = corner_sample(cv, r, t_in, c, -1);
        ++counters_->samples;
        if (start_waits) settle_start(g_in);
        if (sign.feed(t_in, g_in, true) == Feed::Zero) return hit_at(sign.zero_t);
      }
      const double g = corner_sample(cv, r, t_out, c, axis >= 0 && t_out < t_end ? axis : -1);
      ++counters_->samples;
      switch (sign.feed(t_out, g)) {
        case Feed::Zero: return hit_at(sign.zero_t);
        case Feed::Bracket:
          if constexpr (std::is_same_v<Cell, CellPoly>) {
            const Cell p = sampler_.load(cv);
            if (defer_) {
              end_at_cell(c);
              leave(p, r, c, t_in, g_in, t_out, g);
              return true;
            }
            return hit_at(refine(p, r, c, t_in, g_in, t_out, g));
          }
          break;
        case Feed::None: break;
      }
      g_in = g;
      have_in = true;
    } else {
      ++visited;
      Cell p;
      if constexpr (Sampler::kHasBounds) p = have_corners ? sampler_.load(cv) : sampler_.load(c);
      else p = sampler_.load(c);
      if (!have_in) {
        g_in = sample(p, r, t_in, c, -1);
        ++counters_->samples;
        if (start_waits) settle_start(g_in);
        if (sign.feed(t_in, g_in, true) == Feed::Zero) return hit_at(sign.zero_t);
      }
      // Points to test in this cell: the extrema (exact mode), then the exit face.
      double pts[3];
      int np = 0;
      if constexpr (std::is_same_v<Cell, CellPoly>)
        if (opt_.exact) np = extrema(p, r, c, t_in, t_out, pts);
      pts[np++] = t_out;
      double ta = t_in, ga = g_in;
      for (int i = 0; i < np; ++i) {
        const bool face = i == np - 1 && axis >= 0 && t_out < t_end;
        const double g = sample(p, r, pts[i], c, face ? axis : -1);
        ++counters_->samples;
        switch (sign.feed(pts[i], g)) {
          case Feed::Zero: return hit_at(sign.zero_t);
          case Feed::Bracket:
            if constexpr (std::is_same_v<Cell, CellPoly>)
              if (defer_) {
                end_at_cell(c);
                leave(p, r, c, ta, ga, pts[i], g);
                return true;
              }
            return hit_at(refine(p, r, c, ta, ga, pts[i], g));
          case Feed::None: break;
        }
        ta = pts[i];
        ga = g;
      }
      g_in = ga;
      have_in = true;
    }
    // The last cell: no face before t_end (then t_out >= t_end), or the
    // grid's last along the ray.
    if (t_out >= t_end) return end_of_ray();
    // DDA step into the neighbouring cell, one copy per axis so the
    // per-axis values stay in registers (an index into them would keep
    // them in memory, each step's face behind a store).
    auto step_on = [&](auto axis_constant) {
      constexpr int a = decltype(axis_constant)::value;
      if (c[a] == last[a]) return false;
      c[a] += step[a];
      t_face[a] = ((c[a] + face_off[a]) - r.a[a]) * r.inv[a];
      new_brick = (static_cast<unsigned>(c[a] + unit_off[a]) & unit_mask) == 0;
      if constexpr (Masked) bit += bit_step[a];  // within the brick (a new one recomputes it)
      return true;
    };
    const bool stepped = axis == 0   ? step_on(std::integral_constant<int, 0>{})
                         : axis == 1 ? step_on(std::integral_constant<int, 1>{})
                                     : step_on(std::integral_constant<int, 2>{});
    if (!stepped) return end_of_ray();
    t_in = t_out;
  }
}

// Fixed-step sampling (super-resolution volume rendering, section 4.3):
// samples every step_voxels of index-space length, no empty-space
// skipping, the crossing linearly interpolated between the last two samples.
template <class T>
bool fixed_step(const Grid& grid, const T* samples, const TraversalOptions& opt, const IndexRay& r, float iso,
                double t_start, double t_end, Hit* hit, RayCounters* counters) {
  const double blen = std::sqrt(r.b[0] * r.b[0] + r.b[1] * r.b[1] + r.b[2] * r.b[2]);
  const double dt = opt.step_voxels / blen;
  const int cells[3] = {std::max(grid.nx - 1, 1), std::max(grid.ny - 1, 1), std::max(grid.nz - 1, 1)};
  auto field = [&](double t) {
    double f[3];
    int c[3], c1[3];
    for (int ax = 0; ax < 3; ++ax) {
      const double p = r.a[ax] + t * r.b[ax];
      c[ax] = static_cast<int>(std::clamp(std::floor(p), 0.0, cells[ax] - 1.0));
      f[ax] = std::clamp(p - c[ax], 0.0, 1.0);
      c1[ax] = std::min(c[ax] + 1, (ax == 0 ? grid.nx : ax == 1 ? grid.ny : grid.nz) - 1);
    }
    auto v = [&](int i, int j, int k) -> double {
      return static_cast<float>(samples[grid.index(i ? c1[0] : c[0], j ? c1[1] : c[1], k ? c1[2] : c[2])]);
    };
    const double x0 = v(0, 0, 0) + f[0] * (v(1, 0, 0) - v(0, 0, 0));
    const double x1 = v(0, 1, 0) + f[0] * (v(1, 1, 0) - v(0, 1, 0));
    const double x2 = v(0, 0, 1) + f[0] * (v(1, 0, 1) - v(0, 0, 1));
    const double x3 = v(0, 1, 1) + f[0] * (v(1, 1, 1) - v(0, 1, 1));
    const double y0 = x0 + f[1] * (x1 - x0), y1 = x2 + f[1] * (x3 - x2);
    return y0 + f[2] * (y1 - y0) - iso;
  };
  SignState sign;
  double t_prev = t_start, g_prev = 0;
  for (std::int64_t k = 0;; ++k) {
    const double t = std::min(t_start + k * dt, t_end);
    const double g = field(t);
    ++counters->samples;
    switch (sign.feed(t, g)) {
      case Feed::Zero:
        t_prev = sign.zero_t;
        hit->t = t_prev;
        break;
      case Feed::Bracket:
        // Linear interpolation between the last two samples.
        hit->t = t_prev + (t - t_prev) * (g_prev / (g_prev - g));
        break;
      case Feed::None:
        t_prev = t;
        g_prev = g;
        if (t >= t_end) return false;
        continue;
    }
    hit->index = {r.a[0] + hit->t * r.b[0], r.a[1] + hit->t * r.b[1], r.a[2] + hit->t * r.b[2]};
    return true;
  }
}

}  // namespace

Traverser::Traverser(const Grid& grid, const TraversalOptions& options, const Field* field)
    : grid_(grid), options_(options), field_(field), avx2_(simd::active() == simd::Level::Avx2) {
  // A linear filter takes the specialised trilinear path.
  if (field_ && field_->filter().taps() == 2) field_ = nullptr;
  if (options.exact && field_)
    throw std::invalid_argument("exact: only available with the trilinear filter");
  if (options.method == Method::FixedStep && !(options.step_voxels > 0))
    throw std::invalid_argument("step_voxels: must be positive");
  if (options.accuracy.bisections < 0 && !(options.accuracy.epsilon_mm > 0))
    throw std::invalid_argument("accuracy.epsilon_mm: must be positive");
}

ShellSkip::ShellSkip(const Shell& shell) : shell_(&shell) {
  // The box of the occupied macro-cells, in index coordinates.
  int lo[3] = {shell.macro_x(), shell.macro_y(), shell.macro_z()}, hi[3] = {-1, -1, -1};
  for (int k = 0; k < shell.macro_z(); ++k)
    for (int j = 0; j < shell.macro_y(); ++j)
      for (int i = 0; i < shell.macro_x(); ++i) {
        if (!shell.macro_occupied(i, j, k)) continue;
        const int m[3] = {i, j, k};
        for (int ax = 0; ax < 3; ++ax) {
          lo[ax] = std::min(lo[ax], m[ax]);
          hi[ax] = std::max(hi[ax], m[ax]);
        }
      }
  const int cells[3] = {shell.cells_x(), shell.cells_y(), shell.cells_z()};
  empty_ = hi[0] < 0;
  // Chessboard distance transform over the macro-cells: two raster passes
  // over the 26-neighbourhood (exact for this metric), capped at 255.
  mx_ = shell.macro_x();
  my_ = shell.macro_y();
  const int mz = shell.macro_z();
  dist_.assign(static_cast<std::size_t>(mx_) * my_ * mz, 255);
  auto at = [&](int i, int j, int k) -> std::uint8_t& {
    return dist_[i + static_cast<std::size_t>(mx_) * (j + static_cast<std::size_t>(my_) * k)];
  };
  for (int k = 0; k < mz; ++k)
    for (int j = 0; j < my_; ++j)
      for (int i = 0; i < mx_; ++i)
        if (shell.macro_occupied(i, j, k)) at(i, j, k) = 0;
  auto pass = [&](int dir) {
    for (int kk = 0; kk < mz; ++kk)
      for (int jj = 0; jj < my_; ++jj)
        for (int ii = 0; ii < mx_; ++ii) {
          const int i = dir > 0 ? ii : mx_ - 1 - ii, j = dir > 0 ? jj : my_ - 1 - jj,
                    k = dir > 0 ? kk : mz - 1 - kk;
          int best = at(i, j, k);
          // The 13 neighbours already visited in this scan order.
          for (int dk = -1; dk <= 0; ++dk)
            for (int dj = -1; dj <= 1; ++dj)
              for (int di = -1; di <= 1; ++di) {
                if (dk == 0 && (dj > 0 || (dj == 0 && di >= 0))) continue;
                const int ni = i + dir * di, nj = j + dir * dj, nk = k + dir * dk;
                if (ni < 0 || nj < 0 || nk < 0 || ni >= mx_ || nj >= my_ || nk >= mz) continue;
                best = std::min(best, at(ni, nj, nk) + 1);
              }
          at(i, j, k) = static_cast<std::uint8_t>(std::min(best, 255));
        }
  };
  pass(1);
  pass(-1);
  for (int ax = 0; ax < 3 && !empty_; ++ax) {
    lo_[ax] = lo[ax] * Shell::kMacro;
    hi_[ax] = std::min((hi[ax] + 1) * Shell::kMacro, cells[ax]);
  }
}

bool Traverser::first_hit(const Ray& ray, float iso, const Shell* shell, Hit* hit,
                          RayCounters* counters, double t0, double t1) const {
  if (!shell) return first_hit(ray, iso, nullptr, hit, counters, t0, t1);
  const ShellSkip skip(*shell);
  return first_hit(ray, iso, &skip, hit, counters, t0, t1);
}

// Top down from the tree's root, so an iso change reads only the bounds
// below nodes that may hold a crossing: each node's bound contains its
// children's (coarser_bounds), and a bound that holds no widened iso-value
// contains no child bound that does, so a node whose own bound fails keeps
// nothing below it (the implicit kd-tree's descent, Wald et al. 2005).
// Then bottom up, a node is occupied iff a child is (tighter than its own
// bound), and top down again the skip levels; level 0's are written a
// level-1 row at a time for the up to 2x2 brick rows below it.
RangeSkip::RangeSkip(const RangeTree& tree, const std::vector<float>& isos, const Grid* grid) : tree_(&tree) {
  for (float q : isos) {
    if (!std::isfinite(q)) throw std::invalid_argument("range skip: iso-value must be finite");
    keys_.push_back(std::nextafter(q, -std::numeric_limits<float>::infinity()));
    keys_.push_back(std::nextafter(q, std::numeric_limits<float>::infinity()));
  }
  std::sort(keys_.begin(), keys_.end());
  keys_.erase(std::unique(keys_.begin(), keys_.end()), keys_.end());
  if (!tree.usable()) return;
  const int levels = tree.levels();
  auto count = [&](int l) {
    return static_cast<std::size_t>(tree.nodes(l, 0)) * tree.nodes(l, 1) * tree.nodes(l, 2);
  };
  bx_ = static_cast<std::size_t>(tree.nodes(0, 0));
  by_ = static_cast<std::size_t>(tree.nodes(0, 1));
  const std::size_t bz = static_cast<std::size_t>(tree.nodes(0, 2));
  bricks_ = count(0);
  // The occupancy of levels 1 and up, in place in flat_.
  index_.resize(static_cast<std::size_t>(levels));
  std::size_t above_bricks = 0;
  for (int l = 1; l < levels; ++l) {
    index_[l] = {above_bricks, static_cast<std::size_t>(tree.nodes(l, 0)), static_cast<std::size_t>(tree.nodes(l, 1))};
    above_bricks += count(l);
  }
  flat_.assign(above_bricks, 0);
  auto occ = [&](int l) { return flat_.data() + index_[l].offset; };
  // Calls f(child index, child i, j, k) for the up to eight children at
  // level l - 1 of each node at level l for which want(node index) holds.
  auto children = [&](int l, auto&& want, auto&& f) {
    const std::size_t nx = tree.nodes(l, 0), ny = tree.nodes(l, 1), nz = tree.nodes(l, 2);
    const std::size_t cx = tree.nodes(l - 1, 0), cy = tree.nodes(l - 1, 1), cz = tree.nodes(l - 1, 2);
    for (std::size_t k = 0; k < nz; ++k)
      for (std::size_t j = 0; j < ny; ++j)
        for (std::size_t i = 0; i < nx; ++i) {
          const std::size_t node = i + nx * (j + ny * k);
          if (!want(node)) continue;
          for (std::size_t ck = 2 * k; ck < std::min(2 * k + 2, cz); ++ck)
            for (std::size_t cj = 2 * j; cj < std::min(2 * j + 2, cy); ++cj)
              for (std::size_t ci = 2 * i; ci < std::min(2 * i + 2, cx); ++ci)
                f(node, ci + cx * (cj + cy * ck), ci, cj, ck);
        }
  };
  // Candidates: nodes whose own bound and every ancestor's hold a key.
  std::vector<std::vector<std::uint8_t>> cand(static_cast<std::size_t>(levels));
  if (levels > 1) {
    cand[levels - 1].assign(1, crosses(tree.lo_level(levels - 1)[0], tree.hi_level(levels - 1)[0]));
    for (int l = levels - 2; l >= 1; --l) {
      cand[l].assign(count(l), 0);
      const float* lo = tree.lo_level(l).data();
      const float* hi = tree.hi_level(l).data();
      const std::uint8_t* up = cand[l + 1].data();
      children(l + 1, [&](std::size_t n) { return up[n] != 0; },
               [&](std::size_t, std::size_t c, std::size_t, std::size_t, std::size_t) { cand[l][c] = crosses(lo[c], hi[c]); });
    }
  }
  // The bricks under candidates of level 1 (every brick when the tree has
  // one level): kept bits, their count, the box, level 1's occupancy.
  kept_bits_.assign((bricks_ + 63) / 64, 0);
  const float* blo = tree.lo_level(0).data();
  const float* bhi = tree.hi_level(0).data();
  std::size_t box_lo[3] = {bx_, by_, bz}, box_hi[3] = {0, 0, 0};
  auto brick = [&](std::size_t b, std::size_t i, std::size_t j, std::size_t k) {
    if (!crosses(blo[b], bhi[b])) return false;
    kept_bits_[b >> 6] |= std::uint64_t{1} << (b & 63);
    ++kept_;
    const std::size_t m[3] = {i, j, k};
    for (int ax = 0; ax < 3; ++ax) {
      box_lo[ax] = std::min(box_lo[ax], m[ax]);
      box_hi[ax] = std::max(box_hi[ax], m[ax] + 1);
    }
    return true;
  };
  if (levels == 1) {
    brick(0, 0, 0, 0);
  } else {
    std::uint8_t* o1 = occ(1);
    const std::uint8_t* c1 = cand[1].data();
    children(1, [&](std::size_t n) { return c1[n] != 0; },
             [&](std::size_t n, std::size_t b, std::size_t i, std::size_t j, std::size_t k) {
               if (brick(b, i, j, k)) o1[n] = 1;
             });
  }
  cand.clear();
  // Occupancy of levels 2 and up: some child occupied.
  for (int l = 2; l < levels; ++l) {
    std::uint8_t* o = occ(l);
    const std::uint8_t* below = occ(l - 1);
    children(l, [&](std::size_t) { return true; },
             [&](std::size_t n, std::size_t c, std::size_t, std::size_t, std::size_t) { o[n] |= below[c]; });
  }
  // Per node of levels 1 and up, top down: kKept when occupied, else the
  // level of the largest empty node around it (its own level when its
  // parent is occupied, else its parent's).
  std::vector<std::uint8_t> skip_above, here;  // level l + 1's, level l's
  for (int l = levels - 1; l >= 1; --l) {
    const std::size_t nx = tree.nodes(l, 0), ny = tree.nodes(l, 1), nz = tree.nodes(l, 2);
    const std::size_t px = l + 1 < levels ? tree.nodes(l + 1, 0) : 0, py = l + 1 < levels ? tree.nodes(l + 1, 1) : 0;
    const std::uint8_t* o = occ(l);
    here.resize(count(l));
    for (std::size_t k = 0; k < nz; ++k)
      for (std::size_t j = 0; j < ny; ++j) {
        const std::size_t row = nx * (j + ny * k);
        const std::uint8_t* up = l + 1 < levels ? skip_above.data() + px * (j / 2 + py * (k / 2)) : nullptr;
        for (std::size_t i = 0; i < nx; ++i) {
          std::uint8_t e = kKept;
          if (!o[row + i]) {
            e = static_cast<std::uint8_t>(l);
            if (up && up[i / 2] != kKept) e = up[i / 2];
          }
          here[row + i] = e;
        }
      }
    // Level l's occupancy is no longer read: its bytes become the climb.
    std::memcpy(occ(l), here.data(), here.size());
    std::swap(skip_above, here);
  }
  // Bricks: each row from its level-1 row (0 under an occupied node), for
  // the up to 2 x 2 brick rows below it, then the kept bricks.
  skip_level_ = std::make_unique_for_overwrite<std::uint8_t[]>(bricks_);
  if (levels == 1) {
    skip_level_[0] = 0;
  } else {
    const std::size_t px = tree.nodes(1, 0), py = tree.nodes(1, 1), pz = tree.nodes(1, 2);
    std::vector<std::uint8_t> row(bx_);
    for (std::size_t k2 = 0; k2 < pz; ++k2)
      for (std::size_t j2 = 0; j2 < py; ++j2) {
        const std::uint8_t* up = skip_above.data() + px * (j2 + py * k2);
        for (std::size_t i = 0; i < bx_; ++i) row[i] = up[i / 2] == kKept ? 0 : up[i / 2];
        for (std::size_t k = 2 * k2; k < std::min(2 * k2 + 2, bz); ++k)
          for (std::size_t j = 2 * j2; j < std::min(2 * j2 + 2, by_); ++j)
            std::memcpy(skip_level_.get() + bx_ * (j + by_ * k), row.data(), bx_);
      }
  }
  for (std::size_t w = 0; w < kept_bits_.size(); ++w)
    for (std::uint64_t bits = kept_bits_[w]; bits != 0; bits &= bits - 1)
      skip_level_[64 * w + static_cast<std::size_t>(std::countr_zero(bits))] = kKept;
  // The box of the kept bricks, in index coordinates.
  empty_ = kept_ == 0;
  for (int ax = 0; ax < 3 && !empty_; ++ax) {
    lo_[ax] = static_cast<double>(box_lo[ax]) * RangeTree::kBrick;
    hi_[ax] = std::min(static_cast<int>(box_hi[ax]) * RangeTree::kBrick, tree.cells(ax));
  }
  if (grid && tree.fits(*grid)) build_masks(*grid);
}

namespace {

// The cell mask of brick (bi, bj, bk): per cell, the trilinear walk's
// corner test (TrilinearSampler::bounds, then RangeSkip::crosses) from the
// brick's 5^3 samples, the min and max reduced separably over the corner
// pairs along i, j, then k. NaN samples are ignored (the first pair's
// accumulator starts at +-inf, so no partial bound is NaN), and min/max
// that ignore NaN give the same values in any order, so each cell's bound
// is the corner test's. Cells past the grid's last stay 0.
#if defined(__SSE2__)
// The lanes of four cells' bounds [l, h] that hold a crossing: some key q
// with l < q < h, which is RangeSkip::crosses (the first key above l is
// below h iff some key lies in between).
int crossing_lanes(__m128 l, __m128 h, const std::vector<float>& keys) {
  int in = 0;
  for (float key : keys) {
    const __m128 k = _mm_set1_ps(key);
    in |= _mm_movemask_ps(_mm_and_ps(_mm_cmplt_ps(l, k), _mm_cmplt_ps(k, h)));
  }
  return in;
}
#endif

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
// The int16 path below with AVX2: a z layer's 4 x 4 cells in the 16 lanes
// of one vector (lanes 4 y + x, as the mask's bits), the pairs along i
// made per row with SSE2 as below, then reduced over j and k and widened
// to two vectors of 8 floats. The same integer min / max and the same
// exact widening, so the same bits.
__attribute__((target("avx2"))) std::uint64_t brick_mask_int16_avx2(const Grid& g, const std::int16_t* v,
                                                                   const std::vector<float>& keys, int x0, int y0,
                                                                   int z0) {
  constexpr int B = RangeTree::kBrick, S = B + 1;
  // Per z: rows 0-3 (a) and rows 1-4 (b) of the pairs along i.
  __m256i lo_a[S], lo_b[S], hi_a[S], hi_b[S];
  for (int z = 0; z < S; ++z) {
    __m128i lo[S], hi[S];
    for (int y = 0; y < S; ++y) {
      const std::int16_t* row = v + g.index(x0, y0 + y, z0 + z);
      const __m128i p = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(row));
      const __m128i q = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(row + 1));
      lo[y] = _mm_min_epi16(p, q);
      hi[y] = _mm_max_epi16(p, q);
    }
    lo_a[z] = _mm256_set_m128i(_mm_unpacklo_epi64(lo[2], lo[3]), _mm_unpacklo_epi64(lo[0], lo[1]));
    lo_b[z] = _mm256_set_m128i(_mm_unpacklo_epi64(lo[3], lo[4]), _mm_unpacklo_epi64(lo[1], lo[2]));
    hi_a[z] = _mm256_set_m128i(_mm_unpacklo_epi64(hi[2], hi[3]), _mm_unpacklo_epi64(hi[0], hi[1]));
    hi_b[z] = _mm256_set_m128i(_mm_unpacklo_epi64(hi[3], hi[4]), _mm_unpacklo_epi64(hi[1], hi[2]));
  }
  std::uint64_t mask = 0;
  for (int z = 0; z < B; ++z) {
    const __m256i l = _mm256_min_epi16(_mm256_min_epi16(lo_a[z], lo_b[z]), _mm256_min_epi16(lo_a[z + 1], lo_b[z + 1]));
    const __m256i h = _mm256_max_epi16(_mm256_max_epi16(hi_a[z], hi_b[z]), _mm256_max_epi16(hi_a[z + 1], hi_b[z + 1]));
    const __m256 l0 = _mm256_cvtepi32_ps(_mm256_cvtepi16_epi32(_mm256_castsi256_si128(l)));
    const __m256 l1 = _mm256_cvtepi32_ps(_mm256_cvtepi16_epi32(_mm256_extracti128_si256(l, 1)));
    const __m256 h0 = _mm256_cvtepi32_ps(_mm256_cvtepi16_epi32(_mm256_castsi256_si128(h)));
    const __m256 h1 = _mm256_cvtepi32_ps(_mm256_cvtepi16_epi32(_mm256_extracti128_si256(h, 1)));
    int in = 0;
    for (float key : keys) {
      const __m256 k = _mm256_set1_ps(key);
      in |= _mm256_movemask_ps(_mm256_and_ps(_mm256_cmp_ps(l0, k, _CMP_LT_OQ), _mm256_cmp_ps(k, h0, _CMP_LT_OQ)));
      in |= _mm256_movemask_ps(_mm256_and_ps(_mm256_cmp_ps(l1, k, _CMP_LT_OQ), _mm256_cmp_ps(k, h1, _CMP_LT_OQ))) << 8;
    }
    mask |= static_cast<std::uint64_t>(in) << (B * B * z);
  }
  return mask;
}
#endif

template <class T>
std::uint64_t brick_cell_mask(const Grid& g, const T* v, const RangeSkip& skip, int bi, int bj, int bk,
                              [[maybe_unused]] bool avx2) {
  constexpr int B = RangeTree::kBrick, S = B + 1;
  constexpr float inf = std::numeric_limits<float>::infinity();
  const int x0 = bi * B, y0 = bj * B, z0 = bk * B;
  int xs[S], ys[S], zs[S];
  for (int t = 0; t < S; ++t) {
    xs[t] = std::min(x0 + t, g.nx - 1);
    ys[t] = std::min(y0 + t, g.ny - 1);
    zs[t] = std::min(z0 + t, g.nz - 1);
  }
  const int nx = std::min(B, g.nx - 1 - x0), ny = std::min(B, g.ny - 1 - y0), nz = std::min(B, g.nz - 1 - z0);
  std::uint64_t mask = 0;
#if defined(__SSE2__)
  if constexpr (std::is_same_v<T, std::int16_t>) {
    if (x0 + B < g.nx && y0 + B < g.ny && z0 + B < g.nz) {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
      if (avx2) return brick_mask_int16_avx2(g, v, skip.keys(), x0, y0, z0);
#endif
      // int16, a brick inside the grid (no clamped samples): the pairs along
      // i from two overlapping 4-sample loads of each row (pminsw, pmaxsw),
      // reduced over j and k as int16, then widened to float once per row of
      // cells. int16 -> float is exact and monotone, and int16 has no NaN,
      // so every cell's bound is the float path's.
      const std::vector<float>& keys = skip.keys();
      __m128i lo16[S][S], hi16[S][S];  // [z][y], lanes 0-3: cells x0 .. x0 + 3
      for (int z = 0; z < S; ++z)
        for (int y = 0; y < S; ++y) {
          const T* row = v + g.index(x0, y0 + y, z0 + z);
          const __m128i p = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(row));
          const __m128i q = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(row + 1));
          lo16[z][y] = _mm_min_epi16(p, q);
          hi16[z][y] = _mm_max_epi16(p, q);
        }
      auto widen = [](__m128i x) { return _mm_cvtepi32_ps(_mm_srai_epi32(_mm_unpacklo_epi16(x, x), 16)); };
      for (int z = 0; z < B; ++z)
        for (int y = 0; y < B; ++y) {
          const __m128 l = widen(_mm_min_epi16(_mm_min_epi16(lo16[z][y], lo16[z][y + 1]),
                                               _mm_min_epi16(lo16[z + 1][y], lo16[z + 1][y + 1])));
          const __m128 h = widen(_mm_max_epi16(_mm_max_epi16(hi16[z][y], hi16[z][y + 1]),
                                               _mm_max_epi16(hi16[z + 1][y], hi16[z + 1][y + 1])));
          mask |= static_cast<std::uint64_t>(crossing_lanes(l, h, keys)) << (B * (y + B * z));
        }
      return mask;
    }
  }
  // Four cells along i per vector: minps / maxps are the corner test's step
  // (acc = x < acc ? x : acc, keeping acc for a NaN x); crossing_lanes the
  // key test.
  __m128 lx[S][S], hx[S][S];  // [z][y]: the pairs along i
  const __m128 pinf = _mm_set1_ps(inf), minf = _mm_set1_ps(-inf);
  for (int z = 0; z < S; ++z)
    for (int y = 0; y < S; ++y) {
      const T* row = v + g.index(0, ys[y], zs[z]);
      float s[S];
      for (int t = 0; t < S; ++t) s[t] = static_cast<float>(row[xs[t]]);
      const __m128 p = _mm_setr_ps(s[0], s[1], s[2], s[3]), q = _mm_setr_ps(s[1], s[2], s[3], s[4]);
      lx[z][y] = _mm_min_ps(q, _mm_min_ps(p, pinf));
      hx[z][y] = _mm_max_ps(q, _mm_max_ps(p, minf));
    }
  const std::vector<float>& keys = skip.keys();
  const int lanes = (1 << nx) - 1;
  for (int z = 0; z < nz; ++z)
    for (int y = 0; y < ny; ++y) {
      const __m128 l = _mm_min_ps(_mm_min_ps(lx[z][y], lx[z][y + 1]), _mm_min_ps(lx[z + 1][y], lx[z + 1][y + 1]));
      const __m128 h = _mm_max_ps(_mm_max_ps(hx[z][y], hx[z][y + 1]), _mm_max_ps(hx[z + 1][y], hx[z + 1][y + 1]));
      mask |= static_cast<std::uint64_t>(crossing_lanes(l, h, keys) & lanes) << (B * (y + B * z));
    }
#else
  float lx[S][S][B], hx[S][S][B];  // [z][y][cell x]: pairs along i
  for (int z = 0; z < S; ++z)
    for (int y = 0; y < S; ++y) {
      const T* row = v + g.index(0, ys[y], zs[z]);
      float s[S];
      for (int t = 0; t < S; ++t) s[t] = static_cast<float>(row[xs[t]]);
      for (int x = 0; x < B; ++x) {
        float l = s[x] < inf ? s[x] : inf, h = s[x] > -inf ? s[x] : -inf;
        l = s[x + 1] < l ? s[x + 1] : l;
        h = s[x + 1] > h ? s[x + 1] : h;
        lx[z][y][x] = l;
        hx[z][y][x] = h;
      }
    }
  for (int z = 0; z < nz; ++z)
    for (int y = 0; y < ny; ++y)
      for (int x = 0; x < nx; ++x) {
        const float l = std::min(std::min(lx[z][y][x], lx[z][y + 1][x]), std::min(lx[z + 1][y][x], lx[z + 1][y + 1][x]));
        const float h = std::max(std::max(hx[z][y][x], hx[z][y + 1][x]), std::max(hx[z + 1][y][x], hx[z + 1][y + 1][x]));
        if (skip.crosses(l, h)) mask |= std::uint64_t{1} << (x + B * (y + B * z));
      }
#endif
  return mask;
}

}  // namespace

// The ranks of the kept bits and the unmade slots of the kept bricks' cell
// masks (made by cell_mask on first use).
void RangeSkip::build_masks(const Grid& grid) {
  static_assert(RangeTree::kBrick == 4, "a cell mask is the 64 cells of a 4^3 brick");
  block_rank_.assign(kept_bits_.size(), 0);
  std::size_t kept = 0;
  for (std::size_t w = 0; w < kept_bits_.size(); ++w) {
    block_rank_[w] = static_cast<std::uint32_t>(kept);
    kept += static_cast<std::size_t>(std::popcount(kept_bits_[w]));
  }
  masks_ = std::make_unique<std::atomic<std::uint64_t>[]>(kept_);
  for (std::size_t i = 0; i < kept_; ++i) masks_[i].store(kUnmade, std::memory_order_relaxed);
  mask_grid_ = &grid;
  avx2_masks_ = simd::active() == simd::Level::Avx2;
}

std::uint64_t RangeSkip::make_mask(int bi, int bj, int bk) const {
  return mask_grid_->visit([&](const auto* v) { return brick_cell_mask(*mask_grid_, v, *this, bi, bj, bk, avx2_masks_); });
}

// The walk for one ray: clip to the box, then fixed-step or the DDA with
// the sampler of the traverser's filter; `skip...` are the Walk's.
template <class... Skip>
bool Traverser::walk(const Ray& ray, float iso, Hit* hit, RayCounters* counters, double t0, double t1,
                     double t_lead, Bracket* defer, const Skip&... skip) const {
  RayCounters scratch;
  if (!counters) counters = &scratch;
  const IndexRay r = to_index_ray(grid_, ray);
  const int n[3] = {grid_.nx, grid_.ny, grid_.nz};
  double lo, hi;
  if (!clip_to_box(r, n, std::max(t0, 0.0), t1, &lo, &hi)) return false;
  if (options_.method == Method::FixedStep)
    return grid_.visit([&](const auto* s) { return fixed_step(grid_, s, options_, r, iso, lo, hi, hit, counters); });
  if (field_) {
    const FieldSampler sampler(*field_, iso);
    return Walk<FieldSampler>(grid_, options_, skip..., sampler, counters).lead(t_lead).run(r, lo, hi, hit);
  }
  return grid_.visit([&](const auto* samples) {
    using T = std::remove_cv_t<std::remove_pointer_t<decltype(samples)>>;
    const TrilinearSampler<T> sampler(grid_, iso);
    return Walk<TrilinearSampler<T>>(grid_, options_, skip..., sampler, counters)
        .lead(t_lead)
        .defer(defer)
        .run(r, lo, hi, hit);
  });
}

bool Traverser::first_hit(const Ray& ray, float iso, const RangeSkip& range, const Shell* cells, Hit* hit,
                          RayCounters* counters, double t0, double t1, double t_lead, Bracket* defer) const {
  if (defer) defer->pending = false;
  return walk(ray, iso, hit, counters, t0, t1, t_lead, defer, range, cells);
}

bool Traverser::first_hit(const Ray& ray, float iso, const ShellSkip* shell, Hit* hit,
                          RayCounters* counters, double t0, double t1) const {
  return walk(ray, iso, hit, counters, t0, t1, -kInf, nullptr, shell);
}

namespace {

#if defined(__SSE2__)
// kLanes brackets bisected side by side in vector lanes, W doubles a
// vector (2: SSE2, baseline; 4: AVX2, chosen at run time): per lane the
// operations of refine()'s trilinear loop in its order (so its bits, at
// either width), one level a step; a lane stops where refine() would (the
// stop rule, or a midpoint on the iso) and then only rides along. GCC's
// vector types, so one text serves both widths; masks are int64 lanes
// (-1 true), a choice is (m & a) | (~m & b) on the bits.
constexpr int kLanes = 8;

// The vectors of W doubles and of W int64 masks (a dependent vector_size
// is not one in a template: one specialisation per width).
template <int W>
struct Lanes;
template <>
struct Lanes<2> {
  typedef double V __attribute__((vector_size(16)));
  typedef long long M __attribute__((vector_size(16)));
};
template <>
struct Lanes<4> {
  typedef double V __attribute__((vector_size(32)));
  typedef long long M __attribute__((vector_size(32)));
};

template <int W>
[[gnu::always_inline]] inline void refine_lanes(const Bracket* const* br, int n, const Accuracy& acc,
                                                double* t_hit, std::int64_t* bisections) {
  using V = typename Lanes<W>::V;
  using M = typename Lanes<W>::M;
  constexpr int kVectors = kLanes / W;
  V k0[kVectors], k1[kVectors], k2[kVectors], k3[kVectors], t0[kVectors];
  V ta[kVectors], ga[kVectors], tb[kVectors], gb[kVectors], done[kVectors], root[kVectors];
  M neg[kVectors], act[kVectors], zero[kVectors];
  const V half = V{} + 0.5, one = V{} + 1.0, nil = V{};
  const V eps = V{} + acc.epsilon_mm, cap = V{} + static_cast<double>(kMaxRefine);
  const V count = V{} + static_cast<double>(acc.bisections);
  const bool fixed = acc.bisections >= 0;
  for (int v = 0; v < kVectors; ++v) {
    for (int l = 0; l < W; ++l) {
      // Lanes past n repeat the last bracket, inactive from the start.
      const Bracket& p = *br[std::min(W * v + l, n - 1)];
      k0[v][l] = p.k[0];
      k1[v][l] = p.k[1];
      k2[v][l] = p.k[2];
      k3[v][l] = p.k[3];
      t0[v][l] = p.t0;
      ta[v][l] = p.ta;
      ga[v][l] = p.ga;
      tb[v][l] = p.tb;
      gb[v][l] = p.gb;
      act[v][l] = W * v + l < n ? -1 : 0;
    }
    neg[v] = (M)(ga[v] < nil);
    done[v] = nil;
    zero[v] = M{};
    root[v] = nil;
  }
  for (;;) {
    long long any = 0;
    for (int v = 0; v < kVectors; ++v) {
      // refine()'s stop rule before each level.
      const M more = (M)(done[v] < cap) & (fixed ? (M)(done[v] < count) : (M)((tb[v] - ta[v]) >= eps));
      act[v] &= more;
      for (int l = 0; l < W; ++l) any |= act[v][l];
    }
    if (!any) break;
    for (int v = 0; v < kVectors; ++v) {
      const V tm = half * (ta[v] + tb[v]);
      const V s = tm - t0[v];
      const V gm = ((k3[v] * s + k2[v]) * s + k1[v]) * s + k0[v];
      done[v] = done[v] + (V)(act[v] & (M)one);
      const M z = act[v] & (M)(gm == nil);
      root[v] = (V)((z & (M)tm) | (~z & (M)root[v]));
      zero[v] |= z;
      act[v] &= ~z;
      // (gm < 0) == (ga < 0): the midpoint replaces ta, else tb.
      const M right = ~((M)(gm < nil) ^ neg[v]);
      const M ma = act[v] & right, mb = act[v] & ~right;
      ta[v] = (V)((ma & (M)tm) | (~ma & (M)ta[v]));
      ga[v] = (V)((ma & (M)gm) | (~ma & (M)ga[v]));
      tb[v] = (V)((mb & (M)tm) | (~mb & (M)tb[v]));
      gb[v] = (V)((mb & (M)gm) | (~mb & (M)gb[v]));
    }
  }
  for (int l = 0; l < n; ++l) {
    const int v = l / W, i = l % W;
    t_hit[l] = zero[v][i] != 0 ? root[v][i] : falsi(ta[v][i], ga[v][i], tb[v][i], gb[v][i]);
    *bisections += static_cast<std::int64_t>(done[v][i]);
  }
}

void refine_lanes_sse2(const Bracket* const* br, int n, const Accuracy& acc, double* t_hit, std::int64_t* bisections) {
  refine_lanes<2>(br, n, acc, t_hit, bisections);
}
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
__attribute__((target("avx2"))) void refine_lanes_avx2(const Bracket* const* br, int n, const Accuracy& acc,
                                                       double* t_hit, std::int64_t* bisections) {
  refine_lanes<4>(br, n, acc, t_hit, bisections);
}
#endif
#endif

}  // namespace

void Traverser::refine(const Bracket* const* brackets, int n, Hit* hits, RayCounters* counters) const {
  RayCounters scratch;
  if (!counters) counters = &scratch;
  const Accuracy& acc = options_.accuracy;
#if defined(__SSE2__)
  auto lanes = refine_lanes_sse2;
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  if (avx2_) lanes = refine_lanes_avx2;
#endif
  double t[kLanes];
  for (int i = 0; i < n; i += kLanes) {
    const int m = std::min(kLanes, n - i);
    lanes(brackets + i, m, acc, t, &counters->bisections);
    for (int l = 0; l < m; ++l) hit_on_ray(brackets[i + l]->a, brackets[i + l]->b, t[l], &hits[i + l]);
  }
#else
  for (int i = 0; i < n; ++i) {
    const Bracket& b = *brackets[i];
    RayCubic q;
    q.k0 = b.k[0];
    q.k1 = b.k[1];
    q.k2 = b.k[2];
    q.k3 = b.k[3];
    int done = 0;
    hit_on_ray(b.a, b.b, bisect_cubic(q, b.t0, b.ta, b.ga, b.tb, b.gb, acc, &done), &hits[i]);
    counters->bisections += done;
  }
#endif
}

}  // namespace isocast
