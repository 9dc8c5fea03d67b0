// A benchmark input maker (bench/inputs.sh): a real volume resampled onto
// another grid of the same world extent, trilinearly in index space, as
// int16 NIfTI. The first and last samples of each axis stay where they
// were (new column a of the affine = old column a * (n - 1) / (m - 1));
// values are rounded to the nearest integer and clamped to int16.
//
//   build/bench/resample_volume INPUT OUT.nii NX NY NZ
//
// Used to make the 512x512x1000 CT of issue 13 from the CT head
// (256x256x113): a real skull surface on the large grid, never committed.
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <string>
#include <vector>

#include "io/load.h"

namespace {

using namespace isocast;

// Per output index along an axis: the input sample below and the weight of the one above.
struct Tap {
  std::int64_t i0 = 0, i1 = 0;
  double w = 0;
};

std::vector<Tap> taps(std::int64_t n, std::int64_t m) {
  std::vector<Tap> t(static_cast<std::size_t>(m));
  for (std::int64_t o = 0; o < m; ++o) {
    const double x = m > 1 ? static_cast<double>(o) * static_cast<double>(n - 1) / static_cast<double>(m - 1) : 0;
    const std::int64_t i0 = std::min(static_cast<std::int64_t>(std::floor(x)), n - 1);
    t[static_cast<std::size_t>(o)] = {i0, std::min(i0 + 1, n - 1), x - static_cast<double>(i0)};
  }
  return t;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 6) {
    std::fprintf(stderr, "usage: %s INPUT OUT.nii NX NY NZ\n", argv[0]);
    return 2;
  }
  try {
    const Volume in = load_volume(argv[1]);
    std::array<std::int64_t, 3> m{};
    for (int a = 0; a < 3; ++a) {
      m[a] = std::atoll(argv[3 + a]);
      if (m[a] < 1 || m[a] > 4096) throw std::invalid_argument(std::string("bad size ") + argv[3 + a]);
    }
    const auto& n = in.dims;
    const std::vector<Tap> tx = taps(n[0], m[0]), ty = taps(n[1], m[1]), tz = taps(n[2], m[2]);
    std::vector<std::int16_t> out(static_cast<std::size_t>(m[0] * m[1] * m[2]));
    tbb::parallel_for(tbb::blocked_range<std::int64_t>(0, m[2]), [&](const tbb::blocked_range<std::int64_t>& r) {
      for (std::int64_t k = r.begin(); k != r.end(); ++k)
        for (std::int64_t j = 0; j < m[1]; ++j)
          for (std::int64_t i = 0; i < m[0]; ++i) {
            const Tap &a = tx[static_cast<std::size_t>(i)], &b = ty[static_cast<std::size_t>(j)],
                      &c = tz[static_cast<std::size_t>(k)];
            auto v = [&](std::int64_t x, std::int64_t y, std::int64_t z) {
              return static_cast<double>(in.value(x, y, z));
            };
            auto row = [&](std::int64_t y, std::int64_t z) {
              return (1 - a.w) * v(a.i0, y, z) + a.w * v(a.i1, y, z);
            };
            auto slab = [&](std::int64_t z) { return (1 - b.w) * row(b.i0, z) + b.w * row(b.i1, z); };
            const double s = (1 - c.w) * slab(c.i0) + c.w * slab(c.i1);
            out[static_cast<std::size_t>(i + m[0] * (j + m[1] * k))] =
                static_cast<std::int16_t>(std::clamp(std::nearbyint(s), -32768.0, 32767.0));
          }
    });
    Mat4 affine = in.affine;
    for (int a = 0; a < 3; ++a) {
      const double f = m[a] > 1 ? static_cast<double>(n[a] - 1) / static_cast<double>(m[a] - 1) : 1;
      for (int r = 0; r < 3; ++r) affine(r, a) *= f;
    }
    Volume v = Volume::from_int16(m, std::move(out), affine);
    v.modality = in.modality;
    v.window = in.window;
    save_volume(v, argv[2]);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s: %s\n", argv[0], e.what());
    return 1;
  }
  return 0;
}
