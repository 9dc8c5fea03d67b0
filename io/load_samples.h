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

#include "io/load_options.h"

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

// Where the raw bytes of one volume come from: read(pos, len, scratch)
// returns a pointer to bytes [pos, pos + len) of the volume's samples,
// either into memory it holds or into scratch (at least len bytes), which
// it fills. Throws IoError when the bytes cannot be read (truncated file).
using RawSource = std::function<const unsigned char*(std::uint64_t pos, std::size_t len,
                                                     unsigned char* scratch)>;

// A RawSource over bytes in memory (no copy).
RawSource memory_source(const unsigned char* bytes);
// A RawSource reading with pread from fd at offset `start` (no copy beyond
// the scratch chunk); a short read is "file is truncated" naming file.
RawSource pread_source(int fd, std::uint64_t start, std::string file);

// Reads exactly len bytes at offset from fd into dst; throws IoError naming
// file ("file is truncated: ...") when the file ends first.
void pread_exactly(int fd, std::uint64_t offset, unsigned char* dst, std::size_t len,
                   const std::string& file);

// Decodes `count` samples of type t (byte-swapped when swap) as
// raw * slope + inter (computed in double, rounded to float) straight into
// the Volume's final buffer: int16 when every finite rescaled sample is an
// exact int16, float32 otherwise (one allocation of the final size, no
// float temporary). Applies the NonFinitePolicy (load.h): non-finite
// samples are replaced by the finite minimum with a warning that counts
// them, or refused. int16 data with no rescale is read straight into the
// final buffer (byte order fixed in place). Throws IoError naming file
// when non-finite samples are refused, every sample is non-finite, the
// source cannot be read or the volume is invalid.
// Reports bytes read to `progress` (may be null) as "reading samples".
Volume decode_volume(const std::string& file, std::array<std::int64_t, 3> dims, Scalar t, bool swap,
                     double slope, double inter, const RawSource& source, const Mat4& affine,
                     NonFinitePolicy policy, std::vector<std::string> warnings,
                     Progress* progress = nullptr);

// The sample type a volume of type t rescaled by slope, inter is described
// with from its header alone: Int16 when every value t can hold maps to an
// exact int16, Float32 otherwise. A load may still store int16 where the
// header allows more (decode_volume looks at the values: uint16 CT below
// 32768, integer float32), so this is an upper bound of the bytes a load
// takes.
SampleType header_sample_type(Scalar t, double slope, double inter);

// Bytes read between two progress reports of a large read.
inline constexpr std::size_t kProgressBytes = std::size_t{64} << 20;

// A vector of n samples for a volume's final buffer. Its memory is
// advised for transparent huge pages before it is first touched (Linux
// THP in "madvise" mode, Debian's default): a 512x512x900 int16 volume is
// then faulted in 2 MB pages instead of 4 KB ones, which on this 2-core VM
// was most of the load time (numpy does the same for large arrays).
void advise_huge_pages(void* p, std::size_t bytes);
template <typename T>
std::vector<T> final_buffer(std::size_t n) {
  std::vector<T> v;
  v.reserve(n);
  advise_huge_pages(v.data(), n * sizeof(T));
  v.resize(n);
  return v;
}

// Reverses the byte order of n int16 samples in place.
void swap_int16(std::int16_t* s, std::size_t n);

// The Volume of int16 samples already in their final buffer (an IoError
// naming file when dims or affine are invalid).
Volume int16_volume(const std::string& file, std::array<std::int64_t, 3> dims,
                    std::vector<std::int16_t> samples, const Mat4& affine,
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
