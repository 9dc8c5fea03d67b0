// DICOM series: scan a folder, group frames into series, order them in
// space, build the affine (CONVENTIONS.md) and decode the samples.
#include "io/dicom.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cmath>
#include <exception>
#include <limits>
#include <map>
#include <mutex>
#include <set>
#include <sstream>

#include "io/dicom_file.h"
#include "io/dicom_instances.h"
#include "io/dicom_resample.h"
#include "io/dicom_tags.h"
#include "io/error.h"
#include "io/file_access.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;
using dicom::FileInfo;
using dicom::FrameInfo;

// ImageOrientationPatient rows must be unit length and orthogonal to this.
constexpr double kOrthonormalTolerance = 1e-4;
// Frames closer than this along the slice normal share a position (mm).
constexpr double kSamePosition = 0.01;
// A slice may sit this far from the uniform stack through the first and
// last slice: the larger of 0.01 mm and 1 % of the slice step.
constexpr double kUniformAbsolute = 0.01;
constexpr double kUniformRelative = 0.01;
// A gap of about a whole multiple (>= 2, within 0.1) of the median step
// is reported as a missing slice; other irregular steps as non-uniform.
constexpr double kMissingSliceFactor = 1.5;
constexpr double kMissingSliceSlack = 0.1;

struct FrameRef {
  const FileInfo* file;
  std::int64_t frame;
  const FrameInfo& info() const { return file->frame[static_cast<std::size_t>(frame)]; }
};

// Frames of one SeriesInstanceUID that share rows, columns, orientation,
// pixel spacing, image type and series number.
struct Part {
  std::string uid;  // SeriesInstanceUID
  std::string id;   // uid, or uid#n for a part split off a series
  std::vector<FrameRef> frames;
  std::vector<std::string> warnings;
  std::vector<std::string> problems;
  std::int64_t broken_files = 0;
};

struct Scan {
  std::vector<FileInfo> files;  // DICOM images, in path order
  std::size_t scanned = 0;      // every file looked at
  std::vector<std::string> skipped;  // folder entries left out (outside the root, FIFOs, ...)
  dicom::InstanceNotes instances;    // repeated SOPInstanceUIDs, by series
};

// A series laid out in space: frames[t][k] is slice k of time point t.
struct Plan {
  SeriesInfo info;
  std::vector<FrameRef> slices;  // the chosen time point, ordered by k
  std::vector<dicom::Blend> resampled;  // allow_nonuniform: the volume's slices from `slices`; empty: slices as they are
  std::string series_uid;
  std::optional<Window> window;
  bool invert_display = false;
};

std::string fmt(double v, int precision = 4) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s.precision(precision);
  s << v;
  return s.str();
}

std::string name_of(const FrameRef& f) { return f.file->path.string(); }

// Reports progress from worker threads, one at a time; with total_bytes,
// as bytes (the files' sizes) for a rate.
class SharedProgress {
 public:
  SharedProgress(Progress* p, std::size_t total, std::string_view stage, std::uint64_t total_bytes = 0)
      : p_(p), total_(total), stage_(stage), total_bytes_(total_bytes) {}
  void step(std::uint64_t bytes = 0) {
    const std::size_t n = ++done_;
    const std::uint64_t b = done_bytes_ += bytes;
    if (!p_ || total_ == 0) return;
    std::lock_guard lock(mutex_);
    // Steps may take the lock out of order: report the most done so far,
    // so the progress never goes back.
    reported_ = std::max(reported_, b);
    reported_steps_ = std::max(reported_steps_, n);
    if (total_bytes_ > 0) p_->update_bytes(reported_, total_bytes_, stage_);
    else p_->update(static_cast<double>(reported_steps_) / static_cast<double>(total_), stage_);
  }

 private:
  Progress* p_;
  std::size_t total_;
  std::string_view stage_;
  std::atomic<std::size_t> done_{0};
  std::uint64_t total_bytes_ = 0;
  std::atomic<std::uint64_t> done_bytes_{0};
  std::uint64_t reported_ = 0;       // under mutex_
  std::size_t reported_steps_ = 0;   // under mutex_
  std::mutex mutex_;
};

// Runs job(i) for i in [0, n) in parallel; rethrows the failure of the
// lowest index so the error does not depend on scheduling.
template <class Job>
void parallel_jobs(std::size_t n, Job job) {
  std::vector<std::exception_ptr> errors(n);
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, 1), [&](const tbb::blocked_range<std::size_t>& r) {
    for (std::size_t i = r.begin(); i != r.end(); ++i) {
      try {
        job(i);
      } catch (...) {
        errors[i] = std::current_exception();
      }
    }
  });
  for (auto& e : errors)
    if (e) std::rethrow_exception(e);
}

// --- Scan -----------------------------------------------------------------

// The files of a folder (every regular file below it, inside the root,
// except DICOMDIR), or the file itself.
std::vector<fs::path> list_files(const fs::path& path, const InputRoot* root, bool* folder,
                                 std::vector<std::string>* skipped) {
  *folder = open_input(path, root, InputKind::FileOrFolder).is_folder();
  if (!*folder) return {path};
  std::vector<fs::path> out = list_input_files(path, root, skipped);
  std::erase_if(out, [](const fs::path& p) {
    std::string name = p.filename().string();
    std::transform(name.begin(), name.end(), name.begin(), [](unsigned char c) { return std::tolower(c); });
    return name == "dicomdir";
  });
  return out;
}

// Header pass over every file, in parallel (Bosma-independent plumbing).
Scan scan_path(const fs::path& path, const LoadOptions& options) {
  Scan scan;
  bool folder = false;
  const auto paths = list_files(path, options.root, &folder, &scan.skipped);
  std::vector<std::optional<FileInfo>> headers(paths.size());
  SharedProgress bar(options.progress, paths.size(), "reading DICOM headers");
  parallel_jobs(paths.size(), [&](std::size_t i) {
    note_read(options, paths[i]);
    headers[i] = dicom::read_header(paths[i], options.root);
    bar.step();
  });
  scan.scanned = paths.size();
  for (auto& h : headers)
    if (h) scan.files.push_back(std::move(*h));
  scan.instances = dicom::merge_instances(scan.files);
  if (!folder && scan.files.empty()) throw IoError(path.string(), "not a DICOM image file");
  return scan;
}

// What the scan left out, for the warnings of a series and for errors.
std::string skipped_note(const Scan& scan) {
  constexpr std::size_t kNamed = 5;
  std::string s = std::to_string(scan.skipped.size()) + " folder entr" + (scan.skipped.size() == 1 ? "y" : "ies") +
                  " left out (";
  for (std::size_t i = 0; i < scan.skipped.size() && i < kNamed; ++i) s += (i ? "; " : "") + scan.skipped[i];
  return s + (scan.skipped.size() > kNamed ? "; ...)" : ")");
}

// --- Grouping -------------------------------------------------------------

// What must agree between frames of one volume, as a comparable key.
struct GroupKey {
  long series_number;
  std::uint16_t rows, columns;
  std::array<long long, 6> orientation;
  std::array<long long, 2> spacing;
  std::string type;
  auto operator<=>(const GroupKey&) const = default;
};

GroupKey group_key(const FileInfo& f, const FrameInfo& fr) {
  GroupKey k{f.series_number, f.rows, f.columns, {}, {}, fr.frame_type};
  auto q = [](double v) { return std::llround(v * 1e4); };
  if (fr.orientation)
    for (int a = 0; a < 6; ++a) k.orientation[a] = q((*fr.orientation)[a]);
  else
    k.orientation.fill(std::numeric_limits<long long>::min());
  if (fr.pixel_spacing)
    for (int a = 0; a < 2; ++a) k.spacing[a] = q((*fr.pixel_spacing)[a]);
  return k;
}

std::string difference(const GroupKey& a, const GroupKey& b) {
  std::vector<std::string> what;
  if (a.rows != b.rows || a.columns != b.columns) what.push_back("Rows/Columns");
  if (a.orientation != b.orientation) what.push_back("orientation");
  if (a.spacing != b.spacing) what.push_back("pixel spacing");
  if (a.type != b.type) what.push_back("image type");
  if (a.series_number != b.series_number) what.push_back("SeriesNumber");
  std::string s;
  for (const auto& w : what) s += (s.empty() ? "" : ", ") + w;
  return s;
}

const std::vector<std::string>& notes_of(const std::map<std::string, std::vector<std::string>>& notes,
                                         const std::string& uid) {
  static const std::vector<std::string> none;
  const auto it = notes.find(uid);
  return it == notes.end() ? none : it->second;
}

// Groups frames by SeriesInstanceUID, splits each series on GroupKey, and
// names the parts: the largest keeps the UID, the others get uid#2, uid#3.
// Files too broken to name their series are a problem of every series
// (one of them may be a slice of it) and, with `unreadable`, listed there.
std::vector<Part> build_parts(const Scan& scan, std::vector<std::string>* unreadable = nullptr) {
  std::map<std::string, std::map<GroupKey, std::vector<FrameRef>>> by_uid;
  std::map<std::string, std::vector<std::string>> broken;  // uid -> problems
  std::vector<std::string> orphans;                        // broken, no uid
  for (const auto& f : scan.files) {
    if (!f.problem.empty()) {
      (f.series_uid.empty() ? orphans : broken[f.series_uid]).push_back(f.path.string() + ": " + f.problem);
      continue;
    }
    for (std::int64_t i = 0; i < f.frames; ++i)
      by_uid[f.series_uid][group_key(f, f.frame[static_cast<std::size_t>(i)])].push_back({&f, i});
  }
  for (const auto& [uid, problems] : broken) by_uid.try_emplace(uid);
  std::vector<Part> parts;
  for (auto& [uid, groups] : by_uid) {
    // Largest part first; among equal sizes, the one met first in the files.
    std::vector<std::pair<GroupKey, std::vector<FrameRef>>> sorted(groups.begin(), groups.end());
    auto first_met = [](const std::vector<FrameRef>& g) { return std::make_pair(g.front().file->path, g.front().frame); };
    std::sort(sorted.begin(), sorted.end(), [&](const auto& a, const auto& b) {
      if (a.second.size() != b.second.size()) return a.second.size() > b.second.size();
      return first_met(a.second) < first_met(b.second);
    });
    const std::size_t first = parts.size();
    for (std::size_t g = 0; g < sorted.size(); ++g) {
      Part p;
      p.uid = uid;
      p.id = g == 0 ? uid : uid + "#" + std::to_string(g + 1);
      p.frames = std::move(sorted[g].second);
      if (g > 0)
        p.warnings.push_back("split off series " + uid + ": differs in " + difference(sorted[0].first, sorted[g].first));
      parts.push_back(std::move(p));
    }
    if (sorted.size() > 1)
      parts[first].warnings.push_back(std::to_string(sorted.size() - 1) +
                                      " part(s) of this SeriesInstanceUID differ in Rows, Columns, orientation, "
                                      "pixel spacing, image type or SeriesNumber and are listed as " + uid + "#2...");
    if (sorted.empty()) {
      Part p;
      p.uid = p.id = uid;
      parts.push_back(std::move(p));
    }
    for (std::size_t i = first; i < parts.size(); ++i) {
      for (const auto& w : notes_of(scan.instances.warnings, uid)) parts[i].warnings.push_back(w);
      for (const auto& p : notes_of(scan.instances.problems, uid)) parts[i].problems.push_back(p);
      for (const auto& b : broken[uid]) parts[i].problems.push_back("broken file " + b);
      parts[i].broken_files = static_cast<std::int64_t>(broken[uid].size());
    }
  }
  for (auto& p : parts)
    for (const auto& o : orphans) p.problems.push_back("unreadable DICOM file (series unknown) " + o);
  if (unreadable) *unreadable = std::move(orphans);
  return parts;
}

// --- Layout in space --------------------------------------------------------

bool before_in_time(const FrameRef& a, const FrameRef& b) {
  const auto ka = std::make_tuple(a.info().temporal_index, a.file->instance_number, a.file->path, a.frame);
  const auto kb = std::make_tuple(b.info().temporal_index, b.file->instance_number, b.file->path, b.frame);
  return ka < kb;
}

Vec3 row_direction(const FrameInfo& f) {
  const auto& o = *f.orientation;
  return {o[0], o[1], o[2]};
}
Vec3 column_direction(const FrameInfo& f) {
  const auto& o = *f.orientation;
  return {o[3], o[4], o[5]};
}

// ImageOrientationPatient must be orthonormal within 1e-4.
std::string check_orientation(const FrameRef& f) {
  const Vec3 x = row_direction(f.info()), y = column_direction(f.info());
  const double lx = length(x), ly = length(y), d = dot(x, y);
  if (std::abs(lx - 1) <= kOrthonormalTolerance && std::abs(ly - 1) <= kOrthonormalTolerance &&
      std::abs(d) <= kOrthonormalTolerance)
    return {};
  return dicom::describe_tag(dicom::Tag::ImageOrientationPatient) + " of " + name_of(f) +
         " is not orthonormal within 1e-4 (|row| = " + fmt(lx, 6) + ", |column| = " + fmt(ly, 6) +
         ", row . column = " + fmt(d, 6) + ")";
}

double single_slice_step(const FrameInfo& f) {
  if (f.spacing_between_slices && *f.spacing_between_slices > 0) return *f.spacing_between_slices;
  if (f.slice_thickness && *f.slice_thickness > 0) return *f.slice_thickness;
  return 1.0;
}

// Groups frames sorted along the normal into positions.
std::vector<std::vector<FrameRef>> positions_along(std::vector<FrameRef> frames, const Vec3& normal) {
  auto depth = [&](const FrameRef& f) { return dot(*f.info().position, normal); };
  std::sort(frames.begin(), frames.end(), [&](const FrameRef& a, const FrameRef& b) {
    const double da = depth(a), db = depth(b);
    return da != db ? da < db : before_in_time(a, b);
  });
  std::vector<std::vector<FrameRef>> groups;
  for (const auto& f : frames) {
    if (groups.empty() || depth(f) - depth(groups.back().front()) > kSamePosition) groups.emplace_back();
    groups.back().push_back(f);
  }
  for (auto& g : groups) std::sort(g.begin(), g.end(), before_in_time);
  return groups;
}

// A regular repetition (every position the same number of times) is a time
// series; anything else is a duplicate-position problem naming the files.
std::string check_repetition(const std::vector<std::vector<FrameRef>>& groups, std::size_t* repeats) {
  std::size_t lo = groups.front().size(), hi = lo;
  for (const auto& g : groups) {
    lo = std::min(lo, g.size());
    hi = std::max(hi, g.size());
  }
  *repeats = lo;
  if (lo == hi) return {};
  for (const auto& g : groups) {
    if (g.size() != hi) continue;
    const Vec3 p = *g[0].info().position;
    return "duplicate " + dicom::describe_tag(dicom::Tag::ImagePositionPatient) + ": " + name_of(g[0]) + " and " +
           name_of(g[1]) + " are both at (" + fmt(p.x, 3) + ", " + fmt(p.y, 3) + ", " + fmt(p.z, 3) +
           "), and positions occur from " + std::to_string(lo) + " to " + std::to_string(hi) +
           " times (not a regular time series)";
  }
  return {};
}

// Describes how far the slices are from a uniform stack; empty when they
// are within tolerance. *worst_out: the largest distance (mm) of a slice
// from the uniform stack of as many slices through the first and last.
std::string check_uniform(const std::vector<FrameRef>& slices, const Vec3& step, const Vec3& normal,
                          double* worst_out) {
  const Vec3 origin = *slices.front().info().position;
  const double tolerance = std::max(kUniformAbsolute, kUniformRelative * length(step));
  double worst = 0;
  std::size_t worst_k = 0;
  for (std::size_t k = 0; k < slices.size(); ++k) {
    const double dev = length(*slices[k].info().position - (origin + step * static_cast<double>(k)));
    if (dev > worst) worst = dev, worst_k = k;
  }
  *worst_out = worst;
  if (worst <= tolerance) return {};
  std::vector<double> gaps;
  for (std::size_t k = 0; k + 1 < slices.size(); ++k)
    gaps.push_back(dot(*slices[k + 1].info().position - *slices[k].info().position, normal));
  std::vector<double> sorted = gaps;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const double median = sorted[sorted.size() / 2];
  const auto [lo, hi] = std::minmax_element(gaps.begin(), gaps.end());
  const double ratio = *hi / median;
  if (ratio >= kMissingSliceFactor && std::abs(ratio - std::round(ratio)) < kMissingSliceSlack) {
    const std::size_t k = static_cast<std::size_t>(hi - gaps.begin());
    return "missing slice: a gap of " + fmt(*hi, 3) + " mm between " + name_of(slices[k]) + " and " +
           name_of(slices[k + 1]) + " where the series steps " + fmt(median, 3) + " mm";
  }
  return "non-uniform slice spacing: steps along the normal range from " + fmt(*lo, 3) + " to " + fmt(*hi, 3) +
         " mm; slice " + std::to_string(worst_k) + " (" + name_of(slices[worst_k]) + ") lies " + fmt(worst, 3) +
         " mm from a uniform stack (tolerance " + fmt(tolerance, 3) + " mm)";
}

// allow_nonuniform: the grid and weights of dicom/resample.h for the
// slices' depths along the normal.
void resample_uniformly(Plan& plan, const Vec3& normal) {
  std::vector<double> depths;
  for (const auto& f : plan.slices) depths.push_back(dot(*f.info().position, normal));
  plan.resampled = dicom::uniform_blends(depths);
}

// Resampling along the normal keeps each slice's in-plane offset from the
// line through the first and last slice: named when above 0.01 mm.
std::string off_line_note(const std::vector<FrameRef>& slices, const Vec3& span) {
  const Vec3 origin = *slices.front().info().position, u = normalize(span);
  double off = 0;
  for (const auto& f : slices) {
    const Vec3 d = *f.info().position - origin;
    off = std::max(off, length(d - u * dot(d, u)));
  }
  if (off <= kUniformAbsolute) return {};
  return "; slices lie up to " + fmt(off, 3) + " mm off the line through the first and last slice (not corrected)";
}

// Orders a part with full geometry and builds its affine (CONVENTIONS.md).
void lay_out_in_space(const Part& part, const LoadOptions& options, Plan& plan) {
  SeriesInfo& s = plan.info;
  const FrameRef first = part.frames.front();
  if (auto bad = check_orientation(first); !bad.empty()) {
    s.problems.push_back(bad);
    return;
  }
  const Vec3 x = row_direction(first.info()), y = column_direction(first.info());
  const Vec3 normal = cross(x, y);
  // Sort by IPP projected on the slice normal and find repeated positions.
  const auto groups = positions_along(part.frames, normal);
  std::size_t repeats = 1;
  if (auto dup = check_repetition(groups, &repeats); !dup.empty()) {
    s.problems.push_back(dup);
    return;
  }
  std::size_t t = 0;
  if (repeats > 1) {
    if (options.volume_index < 0 || static_cast<std::size_t>(options.volume_index) >= repeats) {
      s.problems.push_back("volume_index " + std::to_string(options.volume_index) + " is out of range: the series has " +
                           std::to_string(repeats) + " time points");
      return;
    }
    t = static_cast<std::size_t>(options.volume_index);
    s.warnings.push_back("each of " + std::to_string(groups.size()) + " positions occurs " + std::to_string(repeats) +
                         " times (a time series): loaded time point " + std::to_string(t) + " (volume_index, 0-based) of " +
                         std::to_string(repeats));
  }
  for (const auto& g : groups) plan.slices.push_back(g[t]);
  const std::size_t n = plan.slices.size();
  // Column 2: (IPP[last] - IPP[first]) / (n - 1), so a tilt is a shear.
  const Vec3 origin = *plan.slices.front().info().position;
  Vec3 step = n > 1 ? (*plan.slices.back().info().position - origin) / static_cast<double>(n - 1)
                    : normal * single_slice_step(first.info());
  if (n > 1) {
    double worst = 0;
    if (auto irregular = check_uniform(plan.slices, step, normal, &worst); !irregular.empty()) {
      if (options.allow_nonuniform) {
        resample_uniformly(plan, normal);
        const Vec3 span = *plan.slices.back().info().position - origin;
        step = span / static_cast<double>(plan.resampled.size() - 1);
        s.warnings.push_back(irregular + "; resampled (allow_nonuniform) onto " + std::to_string(plan.resampled.size()) +
                             " slices " + fmt(length(step), 4) + " mm apart, linearly along the slice normal; the " +
                             "largest displacement of a slice from a uniform stack was " + fmt(worst, 3) + " mm" +
                             off_line_note(plan.slices, span));
      } else {
        s.problems.push_back(irregular + "; refused (allow_nonuniform resamples it onto a uniform grid)");
      }
    }
    const double cosine = std::clamp(std::abs(dot(normalize(step), normal)), 0.0, 1.0);
    const double tilt = std::acos(cosine) * 180.0 / M_PI;
    if (tilt > 0.01) {
      std::string tag = first.file->gantry_tilt ? " (GantryDetectorTilt " + fmt(*first.file->gantry_tilt, 2) + " deg)" : "";
      s.warnings.push_back("gantry tilt: slices step at " + fmt(tilt, 2) + " deg from the slice normal" + tag +
                           "; kept as a sheared affine, not resampled");
    }
  }
  std::array<double, 2> ps{1.0, 1.0};
  if (first.info().pixel_spacing) ps = *first.info().pixel_spacing;
  else s.warnings.push_back("no " + dicom::describe_tag(dicom::Tag::PixelSpacing) + ": 1 mm assumed");
  s.affine = Mat4::from_columns(x * ps[1], y * ps[0], step, origin);
}

// Without positions or orientation: InstanceNumber order, low confidence.
void lay_out_by_instance(const Part& part, Plan& plan) {
  SeriesInfo& s = plan.info;
  plan.slices = part.frames;
  std::sort(plan.slices.begin(), plan.slices.end(), [](const FrameRef& a, const FrameRef& b) {
    return std::make_tuple(a.file->instance_number, a.file->path, a.frame) <
           std::make_tuple(b.file->instance_number, b.file->path, b.frame);
  });
  s.confidence = "low";
  s.warnings.push_back("no " + dicom::describe_tag(dicom::Tag::ImagePositionPatient) + " / " +
                       dicom::describe_tag(dicom::Tag::ImageOrientationPatient) +
                       " on every frame: ordered by InstanceNumber and frame number (low confidence), "
                       "unit directions assumed");
  const FrameInfo& f = plan.slices.front().info();
  Vec3 x{1, 0, 0}, y{0, 1, 0};
  if (f.orientation && check_orientation(plan.slices.front()).empty()) x = row_direction(f), y = column_direction(f);
  std::array<double, 2> ps = f.pixel_spacing.value_or(std::array<double, 2>{1.0, 1.0});
  s.affine = Mat4::from_columns(x * ps[1], y * ps[0], cross(x, y) * single_slice_step(f), f.position.value_or(Vec3{}));
}

// The sample type describe() expects from the header alone: Float32 when
// a rescale is fractional, else Int16. load_dicom decides from the decoded
// values (Int16 only when every value is an exact int16), so an integral
// rescale of values beyond int16 (rare) describes as Int16, loads as Float32.
SampleType expected_type(const std::vector<FrameRef>& frames) {
  for (const auto& f : frames) {
    const FrameInfo& i = f.info();
    if (i.slope != std::floor(i.slope) || i.intercept != std::floor(i.intercept)) return SampleType::Float32;
  }
  return SampleType::Int16;
}

void check_files(const Part& part, SeriesInfo& s) {
  std::set<const FileInfo*> seen;
  for (const auto& f : part.frames) {
    if (!seen.insert(f.file).second) continue;
    std::string name;
    if (!dicom::can_decode(f.file->transfer_syntax, &name))
      s.problems.push_back(f.file->path.string() + ": transfer syntax " + f.file->transfer_syntax + " (" + name +
                           ") cannot be decoded");
    const std::string& pi = f.file->photometric;
    if (!pi.empty() && pi != "MONOCHROME1" && pi != "MONOCHROME2")
      s.problems.push_back(f.file->path.string() + ": " + dicom::describe_tag(dicom::Tag::PhotometricInterpretation) +
                           " " + pi + " is not supported (greyscale only)");
  }
  s.files = static_cast<std::int64_t>(seen.size()) + part.broken_files;
}

Plan analyse(const Part& part, const LoadOptions& options) {
  Plan plan;
  SeriesInfo& s = plan.info;
  s.uid = part.id;
  s.warnings = part.warnings;
  s.problems = part.problems;
  plan.series_uid = part.uid;
  s.files = part.broken_files;
  if (part.frames.empty()) return plan;
  const FileInfo& f0 = *part.frames.front().file;
  s.modality = f0.modality;
  s.description = f0.description;
  // Parts are split on SeriesNumber (GroupKey), so every frame has f0's.
  if (f0.has_series_number) s.series_number = f0.series_number;
  if (!f0.study_uid.empty()) s.study_uid = f0.study_uid;
  check_files(part, s);
  const bool located = std::all_of(part.frames.begin(), part.frames.end(), [](const FrameRef& f) {
    return f.info().position && f.info().orientation;
  });
  if (located) lay_out_in_space(part, options, plan);
  else lay_out_by_instance(part, plan);
  for (const auto& note : f0.notes) s.warnings.push_back(note);
  s.dims = {f0.columns, f0.rows,
            static_cast<std::int64_t>(plan.resampled.empty() ? plan.slices.size() : plan.resampled.size())};
  s.spacing = {length(s.affine.column(0)), length(s.affine.column(1)), length(s.affine.column(2))};
  // A zero spacing (a PixelSpacing of 0, or unreadable as a number) or a
  // degenerate plane makes the voxel-to-patient affine singular: no volume.
  const bool finite = std::all_of(std::begin(s.affine.m), std::end(s.affine.m), [](double v) { return std::isfinite(v); });
  if (!finite || !(std::abs(s.affine.determinant3()) > 0)) {
    const auto num = [](double v) {
      std::ostringstream o;
      o << v;
      return o.str();
    };
    s.problems.push_back("pixel spacing " + num(s.spacing[1]) + " x " + num(s.spacing[0]) + " mm, slice step " +
                         num(s.spacing[2]) + " mm: the voxel-to-patient affine is singular");
  }
  s.type = expected_type(part.frames);
  if (std::any_of(plan.resampled.begin(), plan.resampled.end(), [](const dicom::Blend& b) { return b.w != 0 && b.w != 1; }))
    s.type = SampleType::Float32;  // interpolated
  if (!plan.slices.empty()) plan.window = plan.slices.front().info().window;
  plan.invert_display = s.invert_display = f0.photometric == "MONOCHROME1";
  return plan;
}

// --- Choosing and decoding ---------------------------------------------------

std::string list_parts(const std::vector<Part>& parts) {
  std::string s;
  for (const auto& p : parts) s += (s.empty() ? "" : ", ") + p.id + " (" + std::to_string(p.frames.size()) + " frames)";
  return s;
}

const Part& choose(const std::vector<Part>& parts, const LoadOptions& options, const fs::path& path) {
  if (options.series_uid) {
    for (const auto& p : parts)
      if (p.id == *options.series_uid) return p;
    for (const auto& p : parts)  // a plain UID names the largest part
      if (p.uid == *options.series_uid) return p;
    throw IoError(path.string(), "no series " + *options.series_uid + "; found: " + list_parts(parts));
  }
  std::set<std::string> uids;
  for (const auto& p : parts) uids.insert(p.uid);
  if (uids.size() > 1)
    throw IoError(path.string(), std::to_string(uids.size()) + " series found, choose one (series_uid): " + list_parts(parts));
  return parts.front();
}

struct FileJob {
  const FileInfo* file;
  std::vector<std::int64_t> frames;  // frame numbers in the file
  std::vector<std::int64_t> slots;   // slice index k of each
};

std::vector<FileJob> jobs_for(const std::vector<FrameRef>& slices) {
  std::map<const FileInfo*, std::size_t> index;
  std::vector<FileJob> jobs;
  for (std::size_t k = 0; k < slices.size(); ++k) {
    auto [it, fresh] = index.try_emplace(slices[k].file, jobs.size());
    if (fresh) jobs.push_back({slices[k].file, {}, {}});
    jobs[it->second].frames.push_back(slices[k].frame);
    jobs[it->second].slots.push_back(static_cast<std::int64_t>(k));
  }
  return jobs;
}

// Writes value = stored * slope + intercept into out[offset...]; returns
// false when T is int16 and a value is not exactly an int16.
template <class T>
bool rescale_into(std::span<const std::int32_t> stored, const FrameInfo& f, T* out) {
  if constexpr (std::is_same_v<T, std::int16_t>) {
    // Fast path: slope 1 and an integral intercept need no floating point.
    if (f.slope == 1 && f.intercept == std::floor(f.intercept) && std::abs(f.intercept) < 65536) {
      const auto shift = static_cast<std::int32_t>(f.intercept);
      for (std::size_t p = 0; p < stored.size(); ++p) {
        const std::int32_t v = stored[p] + shift;
        if (v < -32768 || v > 32767) return false;
        out[p] = static_cast<std::int16_t>(v);
      }
      return true;
    }
  }
  for (std::size_t p = 0; p < stored.size(); ++p) {
    const double v = stored[p] * f.slope + f.intercept;
    if constexpr (std::is_same_v<T, std::int16_t>) {
      if (v < -32768 || v > 32767 || v != std::floor(v)) return false;
    }
    out[p] = static_cast<T>(v);
  }
  return true;
}

// Decodes every slice in parallel, one job per file; false when T is int16
// and some value did not fit (the caller then decodes again as float).
template <class T>
bool decode_into(const std::vector<FileJob>& jobs, std::int64_t slice_size, std::vector<T>& out, Progress* progress) {
  std::atomic<bool> fits{true};
  std::uint64_t bytes = 0;
  for (const FileJob& job : jobs) bytes += job.file->identity.size;
  SharedProgress bar(progress, jobs.size(), "decoding DICOM slices", bytes);
  parallel_jobs(jobs.size(), [&](std::size_t j) {
    const FileJob& job = jobs[j];
    dicom::decode_frames(*job.file, job.frames, [&](std::size_t w, std::span<const std::int32_t> stored) {
      if (!fits) return;
      const FrameInfo& f = job.file->frame[static_cast<std::size_t>(job.frames[w])];
      if (!rescale_into(stored, f, out.data() + job.slots[w] * slice_size)) fits = false;
    });
    bar.step(job.file->identity.size);
  });
  return fits;
}

Volume decode(const Plan& plan, const LoadOptions& options) {
  const SeriesInfo& s = plan.info;
  const std::int64_t slice = s.dims[0] * s.dims[1];
  const auto jobs = jobs_for(plan.slices);
  Volume v;
  v.dims = s.dims;
  std::vector<std::int16_t> i16(static_cast<std::size_t>(plan.resampled.empty() ? slice * s.dims[2] : 0));
  if (!plan.resampled.empty()) {
    std::vector<float> read(static_cast<std::size_t>(slice) * plan.slices.size());
    decode_into(jobs, slice, read, options.progress);
    v = Volume::from_float_compact(s.dims, dicom::blend_slices(read, static_cast<std::size_t>(slice), plan.resampled));
  } else if (decode_into(jobs, slice, i16, options.progress)) {
    v.samples = std::move(i16);
  } else {
    i16 = {};
    std::vector<float> f32(static_cast<std::size_t>(slice * s.dims[2]));
    decode_into(jobs, slice, f32, options.progress);
    v.samples = std::move(f32);
  }
  v.affine = s.affine;
  v.modality = s.modality;
  v.series_description = s.description;
  v.series_uid = plan.series_uid;
  v.study_uid = s.study_uid;
  v.series_number = s.series_number;
  v.window = plan.window;
  v.invert_display = plan.invert_display;
  v.warnings = s.warnings;
  v.validate();
  if (options.progress) options.progress->done();
  return v;
}

std::string join(const std::vector<std::string>& items, const std::string& sep) {
  std::string s;
  for (const auto& i : items) s += (s.empty() ? "" : sep) + i;
  return s;
}

}  // namespace

std::vector<SeriesInfo> describe_dicom(const std::filesystem::path& path, const LoadOptions& options,
                                       std::vector<std::string>* unreadable) {
  const Scan scan = scan_path(path, options);
  const auto parts = build_parts(scan, unreadable);
  std::vector<SeriesInfo> out;
  for (const auto& p : parts) {
    out.push_back(analyse(p, options).info);
    if (!scan.skipped.empty()) out.back().warnings.push_back(skipped_note(scan));
  }
  return out;
}

Volume load_dicom(const std::filesystem::path& path, const LoadOptions& options) {
  const Scan scan = scan_path(path, options);
  std::vector<std::string> unreadable;
  const auto parts = build_parts(scan, &unreadable);
  if (parts.empty())
    throw IoError(path.string(), "no DICOM images found (" + std::to_string(scan.scanned) + " files scanned" +
                                     (unreadable.empty() ? "" : "; unreadable: " + join(unreadable, "; ")) +
                                     (scan.skipped.empty() ? "" : "; " + skipped_note(scan)) + ")");
  const Part& part = choose(parts, options, path);
  Plan plan = analyse(part, options);
  if (!scan.skipped.empty()) plan.info.warnings.push_back(skipped_note(scan));
  if (!plan.info.problems.empty())
    throw IoError(path.string(), "series " + part.id + ": " + join(plan.info.problems, "; "));
  if (plan.slices.empty()) throw IoError(path.string(), "series " + part.id + " has no frames");
  // The scan's rows x columns x slices and sample type, before the samples are allocated.
  reserve_samples(options, plan.info.dims, plan.info.type);
  try {
    return decode(plan, options);
  } catch (const std::invalid_argument& e) {  // Volume::validate: a load error like any other
    throw IoError(path.string(), "series " + part.id + ": " + e.what());
  }
}

}  // namespace isocast
