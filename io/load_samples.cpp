#include "io/load_samples.h"

#include <unistd.h>
#include <zlib.h>

#include <atomic>
#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <system_error>

#include "io/error.h"

namespace isocast::detail {
namespace {

template <typename T>
T load_scalar(const unsigned char* p, bool swap) {
  unsigned char b[sizeof(T)];
  std::memcpy(b, p, sizeof(T));
  if (swap)
    for (std::size_t i = 0; i < sizeof(T) / 2; ++i) std::swap(b[i], b[sizeof(T) - 1 - i]);
  T v;
  std::memcpy(&v, b, sizeof(T));
  return v;
}

template <typename T>
void decode_as(const unsigned char* bytes, std::size_t count, bool swap, double slope,
               double inter, float* out) {
  const bool identity = slope == 1.0 && inter == 0.0;
  for (std::size_t n = 0; n < count; ++n) {
    const double raw = static_cast<double>(load_scalar<T>(bytes + n * sizeof(T), swap));
    out[n] = static_cast<float>(identity ? raw : raw * slope + inter);
  }
}

}  // namespace

int scalar_size(Scalar t) {
  switch (t) {
    case Scalar::U8: case Scalar::I8: return 1;
    case Scalar::U16: case Scalar::I16: return 2;
    case Scalar::U32: case Scalar::I32: case Scalar::F32: return 4;
    case Scalar::U64: case Scalar::I64: case Scalar::F64: return 8;
  }
  return 1;
}

bool host_is_little_endian() { return std::endian::native == std::endian::little; }

std::int64_t checked_voxel_count(const std::string& file, std::span<const std::int64_t> dims,
                                 int bytes_per_sample) {
  std::int64_t n = 1;
  for (std::size_t a = 0; a < dims.size(); ++a) {
    if (dims[a] < 1)
      throw IoError(file, "dimension " + std::to_string(a + 1) + " is " +
                              std::to_string(dims[a]) + " (must be at least 1)");
    if (__builtin_mul_overflow(n, dims[a], &n))
      throw IoError(file, "dimensions overflow: their product exceeds 64 bits");
  }
  std::int64_t bytes = 0;
  if (__builtin_mul_overflow(n, std::int64_t{bytes_per_sample}, &bytes))
    throw IoError(file, "dimensions overflow: the sample data would exceed 64 bits of bytes");
  std::int64_t volume = 1;
  for (std::size_t a = 0; a < dims.size() && a < 3; ++a) volume *= dims[a];
  if (volume > kMaxVoxels)
    throw IoError(file, "volume of " + std::to_string(volume) + " voxels exceeds the limit of " +
                            std::to_string(kMaxVoxels));
  return n;
}

void decode_samples(const unsigned char* bytes, std::size_t count, Scalar t, bool swap,
                    double slope, double inter, float* out) {
  switch (t) {
    case Scalar::U8: return decode_as<std::uint8_t>(bytes, count, swap, slope, inter, out);
    case Scalar::I8: return decode_as<std::int8_t>(bytes, count, swap, slope, inter, out);
    case Scalar::U16: return decode_as<std::uint16_t>(bytes, count, swap, slope, inter, out);
    case Scalar::I16: return decode_as<std::int16_t>(bytes, count, swap, slope, inter, out);
    case Scalar::U32: return decode_as<std::uint32_t>(bytes, count, swap, slope, inter, out);
    case Scalar::I32: return decode_as<std::int32_t>(bytes, count, swap, slope, inter, out);
    case Scalar::U64: return decode_as<std::uint64_t>(bytes, count, swap, slope, inter, out);
    case Scalar::I64: return decode_as<std::int64_t>(bytes, count, swap, slope, inter, out);
    case Scalar::F32: return decode_as<float>(bytes, count, swap, slope, inter, out);
    case Scalar::F64: return decode_as<double>(bytes, count, swap, slope, inter, out);
  }
}

Volume make_volume(const std::string& file, std::array<std::int64_t, 3> dims,
                   std::vector<float> samples, const Mat4& affine, NonFinitePolicy policy,
                   std::vector<std::string> warnings) {
  // Count the non-finite samples and find the finite minimum.
  std::int64_t bad = 0;
  float lo = std::numeric_limits<float>::infinity();
  for (float x : samples) {
    if (!std::isfinite(x)) ++bad;
    else if (x < lo) lo = x;
  }
  if (bad > 0) {
    const std::string what = std::to_string(bad) + " of " + std::to_string(samples.size()) +
                             " samples are NaN or infinite";
    if (policy == NonFinitePolicy::Refuse) throw IoError(file, what + " (refused)");
    if (!std::isfinite(lo)) throw IoError(file, "every sample is NaN or infinite");
    for (float& x : samples)
      if (!std::isfinite(x)) x = lo;
    warnings.push_back(what + "; replaced by the minimum " + std::to_string(lo));
  }
  Volume v;
  try {
    v = Volume::from_float_compact(dims, std::move(samples), affine);
  } catch (const std::invalid_argument& e) {
    throw IoError(file, e.what());
  }
  v.warnings = std::move(warnings);
  return v;
}

void write_atomically(const std::filesystem::path& target,
                      const std::function<void(const std::filesystem::path& tmp)>& write) {
  namespace fs = std::filesystem;
  static std::atomic<int> counter{0};
  const fs::path dir = target.parent_path().empty() ? fs::path(".") : target.parent_path();
  if (!fs::is_directory(dir)) throw IoError(target.string(), "output folder does not exist");
  const fs::path tmp = dir / ("." + target.filename().string() + ".tmp-" +
                              std::to_string(::getpid()) + "-" + std::to_string(counter++));
  try {
    write(tmp);
    std::error_code ec;
    fs::rename(tmp, target, ec);
    if (ec) throw IoError(target.string(), "cannot move the written file into place: " + ec.message());
  } catch (...) {
    std::error_code ignored;
    fs::remove(tmp, ignored);
    throw;
  }
}

OutputFile::OutputFile(const std::filesystem::path& path, bool gzip, std::string display_name)
    : name_(std::move(display_name)) {
  // "T" makes zlib write plain bytes; level 6 is zlib's default balance.
  gz_ = gzopen(path.c_str(), gzip ? "wb6" : "wbT");
  if (!gz_) throw IoError(name_, std::string("cannot create file: ") + std::strerror(errno));
}

OutputFile::~OutputFile() {
  if (gz_) gzclose(static_cast<gzFile>(gz_));
}

void OutputFile::write(const void* data, std::size_t bytes) {
  const auto* p = static_cast<const unsigned char*>(data);
  // gzwrite takes an unsigned length: write in chunks of at most 1 GiB.
  while (bytes > 0) {
    const unsigned chunk = static_cast<unsigned>(std::min<std::size_t>(bytes, 1u << 30));
    if (gzwrite(static_cast<gzFile>(gz_), p, chunk) != static_cast<int>(chunk)) {
      int err = 0;
      const char* msg = gzerror(static_cast<gzFile>(gz_), &err);
      throw IoError(name_, std::string("write failed: ") +
                               (err == Z_ERRNO ? std::strerror(errno) : msg));
    }
    p += chunk;
    bytes -= chunk;
  }
}

void OutputFile::close() {
  const int rc = gzclose(static_cast<gzFile>(gz_));
  gz_ = nullptr;
  if (rc != Z_OK) throw IoError(name_, "write failed while closing the file");
}

const unsigned char* sample_bytes(const Volume& v) {
  return std::visit(
      [](const auto& s) { return reinterpret_cast<const unsigned char*>(s.data()); }, v.samples);
}

std::size_t sample_byte_count(const Volume& v) {
  return std::visit([](const auto& s) { return s.size() * sizeof(s[0]); }, v.samples);
}

}  // namespace isocast::detail
