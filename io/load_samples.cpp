#include "io/load_samples.h"

#include <sys/mman.h>
#include <unistd.h>
#include <zlib.h>

#include <atomic>
#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <type_traits>
#include <system_error>

#include "io/error.h"

namespace isocast::detail {

SampleType header_sample_type(Scalar t, double slope, double inter) {
  double lo = 0, hi = 0;
  switch (t) {
    case Scalar::U8: hi = 255; break;
    case Scalar::I8: lo = -128, hi = 127; break;
    case Scalar::I16: lo = -32768, hi = 32767; break;
    default: return SampleType::Float32;  // wider integers and floats
  }
  // Integer slope and intercept keep integers integers; both ends in range.
  if (slope != std::nearbyint(slope) || inter != std::nearbyint(inter)) return SampleType::Float32;
  for (double x : {lo * slope + inter, hi * slope + inter})
    if (!(x >= -32768 && x <= 32767)) return SampleType::Float32;
  return SampleType::Int16;
}
namespace {

// Chunks a RawSource is read in: small enough to stay in cache, a multiple
// of every sample size.
constexpr std::size_t kChunkBytes = std::size_t{1} << 20;

inline std::uint16_t bswap(std::uint16_t u) { return __builtin_bswap16(u); }
inline std::uint32_t bswap(std::uint32_t u) { return __builtin_bswap32(u); }
inline std::uint64_t bswap(std::uint64_t u) { return __builtin_bswap64(u); }

template <typename T>
T load_raw(const unsigned char* p, bool swap) {
  if constexpr (sizeof(T) == 1) {
    T v;
    std::memcpy(&v, p, 1);
    return v;
  } else {
    using U = std::conditional_t<sizeof(T) == 2, std::uint16_t,
                                 std::conditional_t<sizeof(T) == 4, std::uint32_t, std::uint64_t>>;
    U u;
    std::memcpy(&u, p, sizeof u);
    if (swap) u = bswap(u);
    return std::bit_cast<T>(u);
  }
}

// The rescaled sample as the volume stores it: computed in double, rounded to float.
template <typename T>
float rescaled(const unsigned char* p, bool swap, bool identity, double slope, double inter) {
  const double raw = static_cast<double>(load_raw<T>(p, swap));
  return static_cast<float>(identity ? raw : raw * slope + inter);
}

bool is_int16(float x) { return x >= -32768.f && x <= 32767.f && x == std::nearbyint(x); }

// What the first pass learns: non-finite count, finite minimum, and
// whether every finite sample is an exact int16.
struct SampleStats {
  std::int64_t bad = 0;
  float lo = std::numeric_limits<float>::infinity();
  bool int16 = true;
};

template <typename T>
void analyse(const unsigned char* p, std::size_t n, bool swap, bool identity, double slope,
             double inter, SampleStats& st) {
  // Integers without a rescale are whole numbers: only their range matters.
  const bool whole = std::is_integral_v<T> && identity;
  for (std::size_t i = 0; i < n; ++i) {
    const float x = rescaled<T>(p + i * sizeof(T), swap, identity, slope, inter);
    if (!std::isfinite(x)) {
      ++st.bad;
      continue;
    }
    st.lo = std::min(st.lo, x);
    if (st.int16 && !(whole ? (x >= -32768.f && x <= 32767.f) : is_int16(x))) st.int16 = false;
  }
}

// Second pass: n samples into out (int16 or float), non-finite ones as lo.
// False when an int16 output meets a sample that is not one (the file
// changed between the passes).
template <typename T, typename Out>
bool convert(const unsigned char* p, std::size_t n, bool swap, bool identity, double slope,
             double inter, float lo, Out* out) {
  bool ok = true;
  for (std::size_t i = 0; i < n; ++i) {
    float x = rescaled<T>(p + i * sizeof(T), swap, identity, slope, inter);
    if (!std::isfinite(x)) x = lo;
    if constexpr (std::is_same_v<Out, std::int16_t>) {
      if (!(x >= -32768.f && x <= 32767.f)) {
        ok = false;
        x = 0;
      }
      out[i] = static_cast<std::int16_t>(x);
    } else {
      out[i] = x;
    }
  }
  return ok;
}

// Calls f(offset in samples, count, bytes) for each chunk of the source.
template <typename F>
void for_each_chunk(const RawSource& source, std::size_t count, int size, unsigned char* scratch,
                    F&& f) {
  const std::size_t per = kChunkBytes / static_cast<std::size_t>(size);
  for (std::size_t at = 0; at < count; at += per) {
    const std::size_t n = std::min(per, count - at);
    f(at, n, source(at * size, n * size, scratch));
  }
}

Volume finish(const std::string& file, std::array<std::int64_t, 3> dims, Volume v,
              const Mat4& affine, std::vector<std::string> warnings) {
  v.dims = dims;
  v.affine = affine;
  try {
    v.validate();
  } catch (const std::invalid_argument& e) {
    throw IoError(file, e.what());
  }
  v.warnings = std::move(warnings);
  return v;
}

template <typename T>
Volume decode_as(const std::string& file, std::array<std::int64_t, 3> dims, bool swap, double slope,
                 double inter, const RawSource& source, const Mat4& affine, NonFinitePolicy policy,
                 std::vector<std::string> warnings, Progress* progress) {
  const std::size_t count = static_cast<std::size_t>(dims[0] * dims[1] * dims[2]);
  const bool identity = slope == 1.0 && inter == 0.0;
  Volume v;
  if constexpr (std::is_same_v<T, std::int16_t>) {
    if (identity) {  // straight into the final buffer
      auto s = final_buffer<std::int16_t>(count);
      auto* dst = reinterpret_cast<unsigned char*>(s.data());
      const std::size_t total = count * 2;
      for (std::size_t at = 0; at < total; at += kProgressBytes) {
        const std::size_t len = std::min(kProgressBytes, total - at);
        const unsigned char* got = source(at, len, dst + at);
        if (got != dst + at) std::memcpy(dst + at, got, len);
        report_bytes(progress, at + len, total, "reading samples");
      }
      if (swap) swap_int16(s.data(), count);
      v.samples = std::move(s);
      return finish(file, dims, std::move(v), affine, std::move(warnings));
    }
  }
  const auto scratch = std::make_unique_for_overwrite<unsigned char[]>(kChunkBytes);
  SampleStats st;
  for_each_chunk(source, count, sizeof(T), scratch.get(),
                 [&](std::size_t, std::size_t n, const unsigned char* p) {
                   analyse<T>(p, n, swap, identity, slope, inter, st);
                 });
  if (st.bad > 0) {
    const std::string what = std::to_string(st.bad) + " of " + std::to_string(count) +
                             " samples are NaN or infinite";
    if (policy == NonFinitePolicy::Refuse) throw IoError(file, what + " (refused)");
    if (!std::isfinite(st.lo)) throw IoError(file, "every sample is NaN or infinite");
    warnings.push_back(what + "; replaced by the minimum " + std::to_string(st.lo));
  }
  auto decode_into = [&](auto* out) {
    bool ok = true;
    for_each_chunk(source, count, sizeof(T), scratch.get(),
                   [&](std::size_t at, std::size_t n, const unsigned char* p) {
                     ok = convert<T>(p, n, swap, identity, slope, inter, st.lo, out + at) && ok;
                     const std::size_t end = (at + n) * sizeof(T);
                     if (end % kProgressBytes < n * sizeof(T) || at + n == count)
                       report_bytes(progress, end, count * sizeof(T), "converting samples");
                   });
    if (!ok) throw IoError(file, "the file changed while it was read");
  };
  if (st.int16) {
    auto s = final_buffer<std::int16_t>(count);
    decode_into(s.data());
    v.samples = std::move(s);
  } else {
    auto s = final_buffer<float>(count);
    decode_into(s.data());
    v.samples = std::move(s);
  }
  return finish(file, dims, std::move(v), affine, std::move(warnings));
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

void advise_huge_pages(void* p, std::size_t bytes) {
  constexpr std::uintptr_t kHuge = std::uintptr_t{2} << 20;
  if (bytes < 2 * kHuge) return;
  const auto a = reinterpret_cast<std::uintptr_t>(p);
  const std::uintptr_t first = (a + kHuge - 1) & ~(kHuge - 1), last = (a + bytes) & ~(kHuge - 1);
  if (last > first) ::madvise(reinterpret_cast<void*>(first), last - first, MADV_HUGEPAGE);
}

void swap_int16(std::int16_t* s, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i)
    s[i] = std::bit_cast<std::int16_t>(bswap(std::bit_cast<std::uint16_t>(s[i])));
}

void pread_exactly(int fd, std::uint64_t offset, unsigned char* dst, std::size_t len,
                   const std::string& file) {
  std::size_t got = 0;
  while (got < len) {
    const ssize_t n = ::pread(fd, dst + got, std::min<std::size_t>(len - got, std::size_t{1} << 30),
                              static_cast<off_t>(offset + got));
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) throw IoError(file, std::string("read failed: ") + std::strerror(errno));
    if (n == 0)
      throw IoError(file, "file is truncated: it ends " + std::to_string(got) + " bytes into the " +
                              std::to_string(len) + " bytes of samples read from offset " +
                              std::to_string(offset));
    got += static_cast<std::size_t>(n);
  }
}

RawSource memory_source(const unsigned char* bytes) {
  return [bytes](std::uint64_t pos, std::size_t, unsigned char*) { return bytes + pos; };
}

RawSource pread_source(int fd, std::uint64_t start, std::string file) {
  return [fd, start, file = std::move(file)](std::uint64_t pos, std::size_t len,
                                             unsigned char* scratch) -> const unsigned char* {
    pread_exactly(fd, start + pos, scratch, len, file);
    return scratch;
  };
}

Volume decode_volume(const std::string& file, std::array<std::int64_t, 3> dims, Scalar t, bool swap,
                     double slope, double inter, const RawSource& source, const Mat4& affine,
                     NonFinitePolicy policy, std::vector<std::string> warnings, Progress* progress) {
  for (int a = 0; a < 3; ++a)
    if (dims[a] <= 0) throw IoError(file, "volume has a non-positive dimension");
  auto run = [&]<typename T>(T*) {
    return decode_as<T>(file, dims, swap, slope, inter, source, affine, policy, std::move(warnings), progress);
  };
  switch (t) {
    case Scalar::U8: return run(static_cast<std::uint8_t*>(nullptr));
    case Scalar::I8: return run(static_cast<std::int8_t*>(nullptr));
    case Scalar::U16: return run(static_cast<std::uint16_t*>(nullptr));
    case Scalar::I16: return run(static_cast<std::int16_t*>(nullptr));
    case Scalar::U32: return run(static_cast<std::uint32_t*>(nullptr));
    case Scalar::I32: return run(static_cast<std::int32_t*>(nullptr));
    case Scalar::U64: return run(static_cast<std::uint64_t*>(nullptr));
    case Scalar::I64: return run(static_cast<std::int64_t*>(nullptr));
    case Scalar::F32: return run(static_cast<float*>(nullptr));
    case Scalar::F64: return run(static_cast<double*>(nullptr));
  }
  throw IoError(file, "unknown sample type");
}

Volume int16_volume(const std::string& file, std::array<std::int64_t, 3> dims,
                    std::vector<std::int16_t> samples, const Mat4& affine,
                    std::vector<std::string> warnings) {
  Volume v;
  v.samples = std::move(samples);
  return finish(file, dims, std::move(v), affine, std::move(warnings));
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
