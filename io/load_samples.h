// Helpers shared by the NIfTI and NRRD readers and writers: scalar types,
// checked sizes, sample decoding, the non-finite policy and atomic writes.
// Internal to isocast_io (not included outside io/).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <span>
#include <string>
#include <vector>

#include "io/load.h"

namespace isocast::detail {

// Scalar sample types on disk.
enum class Scalar { U8, I8, U16, I16, U32, I32, U64, I64, F32, F64 };

int scalar_size(Scalar t);
bool host_is_little_endian();

// The largest volume a loader accepts (voxels of one 3D volume).
inline constexpr std::int64_t kMaxVoxels = std::int64_t{1} << 32;

// Product of dims, checked: throws IoError (naming file) when a dimension is
// below 1, the product (times bytes_per_sample) overflows int64, or the
// 3D volume exceeds kMaxVoxels.
std::int64_t checked_voxel_count(const std::string& file, std::span<const std::int64_t> dims,
                                 int bytes_per_sample);

// Decodes count samples of type t at bytes (byte-swapped when swap) into
// out as raw * slope + inter, computed in double.
void decode_samples(const unsigned char* bytes, std::size_t count, Scalar t, bool swap,
                    double slope, double inter, float* out);

// Applies the NonFinitePolicy (load.h) to samples, then builds the Volume,
// int16 when every sample is an exact int16, float32 otherwise. Throws
// IoError naming file when non-finite samples are refused or all samples
// are non-finite.
Volume make_volume(const std::string& file, std::array<std::int64_t, 3> dims,
                   std::vector<float> samples, const Mat4& affine, NonFinitePolicy policy,
                   std::vector<std::string> warnings);

// Writes target through a temporary file in the same folder, renamed into
// place only when write(tmp) returns; on any error the temporary is removed
// and the error rethrown, so target is never left half-written.
void write_atomically(const std::filesystem::path& target,
                      const std::function<void(const std::filesystem::path& tmp)>& write);

// A file written through zlib: gzip-compressed, or plain when gzip is false.
// Every failure throws IoError naming the file.
class OutputFile {
 public:
  OutputFile(const std::filesystem::path& path, bool gzip, std::string display_name);
  ~OutputFile();
  OutputFile(const OutputFile&) = delete;
  OutputFile& operator=(const OutputFile&) = delete;
  void write(const void* data, std::size_t bytes);
  void close();

 private:
  void* gz_ = nullptr;
  std::string name_;
};

// Samples of a volume as they are written: int16 or float32, host order.
const unsigned char* sample_bytes(const Volume& v);
std::size_t sample_byte_count(const Volume& v);

}  // namespace isocast::detail
