// The one in-memory volume every loader produces and the renderer consumes.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "core/geometry.h"

namespace isocast {

enum class SampleType : std::uint8_t { Int16, Float32 };

const char* to_string(SampleType t);

struct Window {
  double center = 0;
  double width = 1;
};

// A scalar voxel grid: samples after rescale (CT in Hounsfield units), i
// fastest, then j, then k (CONVENTIONS.md). Samples are int16 when the
// rescaled values are exactly representable as int16, float32 otherwise.
// Holds no patient-identifying fields.
struct Volume {
  std::array<std::int64_t, 3> dims{0, 0, 0};
  std::variant<std::vector<std::int16_t>, std::vector<float>> samples;
  Mat4 affine = Mat4::identity();  // voxel (i, j, k, 1) -> LPS mm
  std::string modality;             // "CT", "MR", ... or "" when unknown
  std::string series_description;
  std::optional<std::string> series_uid;  // DICOM SeriesInstanceUID, if any
  std::optional<std::string> study_uid;   // DICOM StudyInstanceUID, if any
  std::optional<long> series_number;      // DICOM SeriesNumber, if any
  std::optional<Window> window;           // default display window
  bool invert_display = false;            // MONOCHROME1: values kept, display inverted
  std::vector<std::string> warnings;      // raised while loading

  SampleType type() const {
    return std::holds_alternative<std::vector<std::int16_t>>(samples) ? SampleType::Int16
                                                                      : SampleType::Float32;
  }
  std::int64_t voxel_count() const { return dims[0] * dims[1] * dims[2]; }
  std::int64_t index(std::int64_t i, std::int64_t j, std::int64_t k) const {
    return i + dims[0] * (j + dims[1] * k);
  }
  // Sample at an integer index (no bounds check beyond debug asserts).
  float value(std::int64_t i, std::int64_t j, std::int64_t k) const;
  float value(std::int64_t linear) const;
  // Voxel spacing in mm: the lengths of the affine's first three columns.
  Vec3 spacing() const;
  // Smallest and largest sample (0, 0 for an empty volume).
  std::pair<float, float> range() const;
  // All samples as float32 (a copy).
  std::vector<float> to_float() const;
  // Throws std::invalid_argument when dims, sample count or affine are inconsistent.
  void validate() const;

  // Builders for phantoms and tests.
  static Volume from_float(std::array<std::int64_t, 3> dims, std::vector<float> v,
                           const Mat4& affine = Mat4::identity());
  static Volume from_int16(std::array<std::int64_t, 3> dims, std::vector<std::int16_t> v,
                           const Mat4& affine = Mat4::identity());
  // Stores float samples as int16 when every value is an integer within range.
  static Volume from_float_compact(std::array<std::int64_t, 3> dims, std::vector<float> v,
                                   const Mat4& affine = Mat4::identity());
};

// True when every sample is an integer in [-32768, 32767].
bool fits_int16_exactly(const std::vector<float>& v);

}  // namespace isocast
