// NIfTI-1 / NIfTI-2 through niftilib (nifti2_io.h reads both versions).
// Header bytes are checked here first so that a broken file gets an error
// naming what is wrong; niftilib then reads the header and one volume.
#include "io/nifti.h"

#include <libdeflate.h>
#include <nifti2_io.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <optional>
#include <tuple>

#include "io/error.h"
#include "io/file_access.h"
#include "io/load_samples.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;
using detail::Scalar;

// The fields of the raw header that decide whether niftilib may read it.
struct RawHeader {
  int version = 1;  // 1 or 2
  bool swapped = false;
  std::array<std::int64_t, 8> dim{};
  int datatype = 0;
  bool one_file = true;  // magic "n+1"/"n+2"; "ni1"/"ni2" name a .hdr/.img pair
  unsigned char bytes[540] = {};
};

template <typename T>
T field(const unsigned char* bytes, std::size_t offset, bool swap) {
  unsigned char b[sizeof(T)];
  std::memcpy(b, bytes + offset, sizeof(T));
  if (swap) std::reverse(b, b + sizeof(T));
  T v;
  std::memcpy(&v, b, sizeof(T));
  return v;
}

std::string lower_name(const fs::path& path) {
  std::string name = path.filename().string();
  std::transform(name.begin(), name.end(), name.begin(), ::tolower);
  return name;
}

// The other file of a .hdr/.img pair: `path` with its extension (before
// any .gz) replaced by `ext` ("hdr" or "img", upper case when path's is),
// compressed or not, the spelling of `path` first; opened through
// open_input (inside the root, regular). nullopt when there is none.
std::optional<InputFile> open_sibling(const fs::path& path, const std::string& ext, const InputRoot* root) {
  std::string name = path.filename().string();
  const bool gz = lower_name(path).ends_with(".gz");
  if (gz) name.resize(name.size() - 3);
  const auto dot = name.rfind('.');
  if (dot == std::string::npos || dot == 0 || dot + 1 == name.size()) return std::nullopt;
  const bool upper = std::isupper(static_cast<unsigned char>(name[dot + 1]));
  std::string e = ext;
  if (upper) std::transform(e.begin(), e.end(), e.begin(), ::toupper);
  const std::string base = name.substr(0, dot + 1) + e;
  const std::string first = gz ? base + ".gz" : base, second = gz ? base : base + ".gz";
  for (const std::string& candidate : {first, second})
    if (auto f = open_input_if_exists(path.parent_path() / candidate, root)) return f;
  return std::nullopt;
}

// The header: the .nii itself, or the .hdr next to an .img.
InputFile open_header(const fs::path& path, const InputRoot* root) {
  const std::string name = lower_name(path);
  const bool img = name.ends_with(".img") || name.ends_with(".img.gz");
  if (!img) return open_input(path, root);
  auto hdr = open_sibling(path, "hdr", root);
  if (!hdr) throw IoError(path.string(), "no .hdr header found next to this .img file");
  return std::move(*hdr);
}

// zlib reading an open file from its start (plain and gzip files alike).
gzFile open_gz(const InputFile& f, const std::string& what) {
  const int fd = ::dup(f.fd());
  if (fd < 0 || ::lseek(fd, 0, SEEK_SET) != 0) {
    if (fd >= 0) ::close(fd);
    throw IoError(f.path().string(), "cannot " + what + ": " + std::strerror(errno));
  }
  gzFile gz = gzdopen(fd, "rb");
  if (!gz) {
    ::close(fd);
    throw IoError(f.path().string(), "cannot " + what);
  }
  return gz;
}

// Reads up to 540 header bytes.
std::size_t read_header_bytes(const InputFile& file, unsigned char* buf, std::size_t size) {
  gzFile gz = open_gz(file, "read the header");
  const int n = gzread(gz, buf, static_cast<unsigned>(size));
  gzclose(gz);
  if (n < 0) throw IoError(file.path().string(), "cannot read the header (corrupt compressed data)");
  return static_cast<std::size_t>(n);
}

// Step 1 of loading: sizeof_hdr tells NIfTI-1 (348) from NIfTI-2 (540) and
// the byte order; then the magic, dim[] and datatype are checked.
RawHeader check_raw_header(const InputFile& input) {
  const std::string file = input.path().string();
  RawHeader h;
  unsigned char* b = h.bytes;
  const std::size_t n = read_header_bytes(input, b, sizeof h.bytes);
  if (n < 348) throw IoError(file, "file too short for a NIfTI header (" + std::to_string(n) + " bytes)");
  const std::int32_t size = field<std::int32_t>(b, 0, false);
  const std::int32_t size_swapped = field<std::int32_t>(b, 0, true);
  if (size == 348 || size == 540) {
    h.version = size == 348 ? 1 : 2;
  } else if (size_swapped == 348 || size_swapped == 540) {
    h.version = size_swapped == 348 ? 1 : 2;
    h.swapped = true;
  } else {
    throw IoError(file, "wrong sizeof_hdr " + std::to_string(size) +
                            " (348 for NIfTI-1 or 540 for NIfTI-2 expected)");
  }
  if (h.version == 2 && n < 540) throw IoError(file, "NIfTI-2 header is truncated");
  const bool swap = h.swapped;
  if (h.version == 1) {
    h.one_file = std::memcmp(b + 344, "n+1\0", 4) == 0;
    const bool ok = h.one_file || std::memcmp(b + 344, "ni1\0", 4) == 0;
    if (!ok) throw IoError(file, "bad magic: not a NIfTI-1 header (expected \"n+1\" or \"ni1\")");
    for (int a = 0; a < 8; ++a) h.dim[a] = field<std::int16_t>(b, 40 + 2 * a, swap);
    h.datatype = field<std::int16_t>(b, 70, swap);
  } else {
    // Only the first 4 bytes: niftilib 3.0 writes zeros for "\r\n\032\n".
    h.one_file = std::memcmp(b + 4, "n+2\0", 4) == 0;
    const bool ok = h.one_file || std::memcmp(b + 4, "ni2\0", 4) == 0;
    if (!ok) throw IoError(file, "bad magic: not a NIfTI-2 header (expected \"n+2\" or \"ni2\")");
    h.datatype = field<std::int16_t>(b, 12, swap);
    for (int a = 0; a < 8; ++a) h.dim[a] = field<std::int64_t>(b, 16 + 8 * a, swap);
  }
  return h;
}

Scalar scalar_of(int datatype, const std::string& file) {
  switch (datatype) {
    case DT_UINT8: return Scalar::U8;
    case DT_INT8: return Scalar::I8;
    case DT_UINT16: return Scalar::U16;
    case DT_INT16: return Scalar::I16;
    case DT_UINT32: return Scalar::U32;
    case DT_INT32: return Scalar::I32;
    case DT_UINT64: return Scalar::U64;
    case DT_INT64: return Scalar::I64;
    case DT_FLOAT32: return Scalar::F32;
    case DT_FLOAT64: return Scalar::F64;
    default: break;
  }
  throw IoError(file, "datatype " + std::to_string(datatype) +
                          " is not a supported scalar type (complex, RGB, binary and "
                          "float128 data cannot be rendered)");
}

// Step 1b: the type is a renderable scalar; dim[] is sane.
void check_dims_and_type(const RawHeader& h, const std::string& file) {
  if (h.dim[0] < 1 || h.dim[0] > 7)
    throw IoError(file, "dim[0] is " + std::to_string(h.dim[0]) + " (must be 1 to 7)");
  const int bytes = detail::scalar_size(scalar_of(h.datatype, file));
  const std::vector<std::int64_t> dims(h.dim.begin() + 1, h.dim.begin() + 1 + h.dim[0]);
  detail::checked_voxel_count(file, dims, bytes);
}

// Step 2: sizes. Every dim[1..dim[0]] at least 1, the product must not
// overflow, and an uncompressed file must hold all the samples it promises.
void check_sizes(const RawHeader& h, const std::string& file, const InputFile& data,
                 std::int64_t data_offset) {
  const std::string data_file = data.path().string();
  const std::vector<std::int64_t> dims(h.dim.begin() + 1, h.dim.begin() + 1 + h.dim[0]);
  const int bytes = detail::scalar_size(scalar_of(h.datatype, file));
  const std::int64_t total = detail::checked_voxel_count(file, dims, bytes) * bytes;
  std::string lower = data_file;
  std::transform(lower.begin(), lower.end(), lower.begin(), ::tolower);
  if (lower.ends_with(".gz")) return;  // checked when the data is inflated
  const double offset = static_cast<double>(data_offset);
  const auto have = data.size();
  if (static_cast<double>(have) < offset + static_cast<double>(total))
    throw IoError(data_file, "file is truncated: " + std::to_string(have) + " bytes, but the header "
                             "promises " + std::to_string(total) + " bytes of samples from offset " +
                             std::to_string(static_cast<std::int64_t>(offset)));
}

Mat4 to_mat4(const nifti_dmat44& a) {
  Mat4 m;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) m(r, c) = a.m[r][c];
  return m;
}

// RAS to LPS: negate the first two rows (CONVENTIONS.md).
Mat4 flip_xy(Mat4 m) {
  for (int c = 0; c < 4; ++c) {
    m(0, c) = 0.0 - m(0, c);  // 0 - x: no negative zeros
    m(1, c) = 0.0 - m(1, c);
  }
  return m;
}

// Largest distance between where two affines put the grid's corners.
double corner_distance(const Mat4& a, const Mat4& b, const std::array<std::int64_t, 3>& dims) {
  double worst = 0;
  for (int corner = 0; corner < 8; ++corner) {
    const Vec3 p{(corner & 1) ? double(dims[0] - 1) : 0.0, (corner & 2) ? double(dims[1] - 1) : 0.0,
                 (corner & 4) ? double(dims[2] - 1) : 0.0};
    worst = std::max(worst, length(a.transform_point(p) - b.transform_point(p)));
  }
  return worst;
}

// Step 3: the affine. sform when sform_code > 0, else qform when
// qform_code > 0, else diag(pixdim) (CONVENTIONS.md); RAS to LPS; in mm.
Mat4 choose_affine(const nifti_image& nim, const std::array<std::int64_t, 3>& dims,
                   std::vector<std::string>& warnings) {
  Mat4 ras;
  if (nim.sform_code > 0) {
    ras = to_mat4(nim.sto_xyz);
    if (nim.qform_code > 0) {
      const double d = corner_distance(ras, to_mat4(nim.qto_xyz), dims);
      if (d > 1e-3)
        warnings.push_back("sform and qform disagree (corners up to " + std::to_string(d) +
                           " mm apart); using the sform");
    }
  } else if (nim.qform_code > 0) {
    ras = to_mat4(nim.qto_xyz);
  } else {
    ras = Mat4::identity();
    for (int a = 0; a < 3; ++a) {
      const double p = nim.pixdim[a + 1];
      ras(a, a) = std::isfinite(p) && p > 0 ? p : 1.0;
    }
    warnings.push_back("no sform or qform: affine is diag(pixdim), orientation unknown");
  }
  ras(3, 0) = ras(3, 1) = ras(3, 2) = 0;
  ras(3, 3) = 1;
  double to_mm = 1;
  const int units = XYZT_TO_SPACE(nim.xyz_units);
  if (units == NIFTI_UNITS_METER) to_mm = 1000;
  if (units == NIFTI_UNITS_MICRON) to_mm = 1e-3;
  if (to_mm != 1) {
    warnings.push_back(std::string("spatial units are ") +
                       (units == NIFTI_UNITS_METER ? "metres" : "microns") + ", scaled to mm");
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) ras(r, c) *= to_mm;
  }
  return flip_xy(ras);
}

struct NimDeleter {
  void operator()(nifti_image* nim) const { nifti_image_free(nim); }
};
using NimPtr = std::unique_ptr<nifti_image, NimDeleter>;

// niftilib's image description of the header bytes read from the opened
// file (nifti_image_read would open the file again by name); `name` only
// gives niftilib the file names it records.
nifti_image* nim_of(const RawHeader& raw, const std::string& name) {
  if (raw.version == 1) {
    nifti_1_header h;
    std::memcpy(&h, raw.bytes, sizeof h);
    return nifti_convert_n1hdr2nim(h, name.c_str());
  }
  nifti_2_header h;
  std::memcpy(&h, raw.bytes, sizeof h);
  return nifti_convert_n2hdr2nim(h, name.c_str());
}

// Step 4: which volume of a 4D (or higher) file; warns when others exist.
std::int64_t pick_volume(const nifti_image& nim, int volume_index,
                                        const std::string& file,
                                        std::vector<std::string>& warnings) {
  const std::int64_t nt = nim.dim[0] >= 4 ? nim.dim[4] : 1;
  if (volume_index < 0 || volume_index >= nt)
    throw IoError(file, "volume index " + std::to_string(volume_index) + " out of range (file has " +
                            std::to_string(nt) + " volume" + (nt == 1 ? ")" : "s)"));
  if (nt > 1)
    warnings.push_back("4D file with " + std::to_string(nt) + " volumes: loaded volume " +
                       std::to_string(volume_index));
  for (int a = 5; a <= 7; ++a)
    if (nim.dim[0] >= a && nim.dim[a] > 1)
      warnings.push_back("dimension " + std::to_string(a) + " has " + std::to_string(nim.dim[a]) +
                         " entries: loaded the first");
  return volume_index;
}

// scl_slope of 0 or non-finite means no scaling (NIfTI-1 spec, as nibabel).
std::pair<double, double> rescale_of(const nifti_image& nim) {
  const double slope = nim.scl_slope;
  if (slope == 0 || !std::isfinite(slope)) return {1.0, 0.0};
  return {slope, std::isfinite(nim.scl_inter) ? nim.scl_inter : 0.0};
}

// Reads len bytes from `start` (decompressed offset) of a plain or
// gzip-compressed file through zlib into dst.
void gz_read_exactly(const InputFile& data, std::int64_t start, unsigned char* dst, std::size_t len,
                     Progress* progress) {
  const std::string file = data.path().string();
  gzFile gz = open_gz(data, "open the sample data");
  std::unique_ptr<gzFile_s, decltype(&gzclose)> closer(gz, &gzclose);
  gzbuffer(gz, 1 << 17);
  if (gzseek(gz, static_cast<z_off_t>(start), SEEK_SET) != start)
    throw IoError(file, "sample data is truncated or corrupt (cannot reach offset " +
                            std::to_string(start) + ")");
  std::size_t got = 0;
  while (got < len) {
    const unsigned chunk = static_cast<unsigned>(std::min<std::size_t>(len - got, detail::kProgressBytes));
    const int n = gzread(gz, dst + got, chunk);
    if (n <= 0) break;
    got += static_cast<std::size_t>(n);
    report_bytes(progress, got, len, "inflating samples");
  }
  if (got < len)
    throw IoError(file, "sample data is truncated or corrupt (read " + std::to_string(got) + " of " +
                            std::to_string(len) + " bytes)");
}

bool starts_gzip(const InputFile& f) {
  unsigned char m[2] = {0, 0};
  return ::pread(f.fd(), m, 2, 0) == 2 && m[0] == 0x1f && m[1] == 0x8b;
}

// A .nii.gz whose one gzip member holds exactly out_len bytes inflated
// into out by libdeflate (whole-buffer, about twice zlib's speed). False
// for anything else (more members, trailing data, corrupt or short data),
// which the zlib stream then reads and reports.
bool inflate_whole(const InputFile& data, unsigned char* out, std::size_t out_len) {
  const std::size_t in_len = static_cast<std::size_t>(data.size());
  const auto in = std::make_unique_for_overwrite<unsigned char[]>(in_len);
  detail::advise_huge_pages(in.get(), in_len);
  try {
    detail::pread_exactly(data.fd(), 0, in.get(), in_len, data.path().string());
  } catch (const IoError&) {
    return false;  // shrank under us: zlib reports it
  }
  libdeflate_decompressor* d = libdeflate_alloc_decompressor();
  if (!d) return false;
  std::size_t used = 0, produced = 0;
  const libdeflate_result r =
      libdeflate_gzip_decompress_ex(d, in.get(), in_len, out, out_len, &used, &produced);
  libdeflate_free_decompressor(d);
  return r == LIBDEFLATE_SUCCESS && produced == out_len;
}

// Step 5: one volume's samples straight into the Volume's final buffer.
// Plain files are read with pread from the open descriptor; gzip files are
// inflated with libdeflate when the file holds one volume, else streamed
// through zlib. Not niftilib: it silently turns NaN and infinite samples into 0.
Volume read_samples(const InputFile& data, const std::string& file, std::int64_t offset,
                    std::int64_t pick, std::int64_t volumes, Scalar type, bool swap, double slope,
                    double inter, const std::array<std::int64_t, 3>& dims, const Mat4& affine,
                    NonFinitePolicy policy, std::vector<std::string> warnings, Progress* progress) {
  const std::int64_t voxels = dims[0] * dims[1] * dims[2];
  const std::size_t volume_bytes = static_cast<std::size_t>(voxels * detail::scalar_size(type));
  const std::int64_t start = offset + pick * static_cast<std::int64_t>(volume_bytes);
  const std::string data_file = data.path().string();
  if (!starts_gzip(data))
    return detail::decode_volume(file, dims, type, swap, slope, inter,
                                 detail::pread_source(data.fd(), start, data_file), affine, policy,
                                 std::move(warnings), progress);
  const bool whole = volumes == 1 && offset >= 0;
  if (type == Scalar::I16 && slope == 1.0 && inter == 0.0) {
    // int16 without a rescale: inflated into the final buffer itself (the
    // header first, then moved down over it).
    const std::size_t lead = static_cast<std::size_t>(whole ? offset : 0);
    auto s = detail::final_buffer<std::int16_t>(static_cast<std::size_t>(voxels) + (lead + 1) / 2);
    auto* bytes = reinterpret_cast<unsigned char*>(s.data());
    if (whole && inflate_whole(data, bytes, lead + volume_bytes)) {
      std::memmove(bytes, bytes + lead, volume_bytes);
    } else {
      gz_read_exactly(data, start, bytes, volume_bytes, progress);
    }
    s.resize(static_cast<std::size_t>(voxels));
    if (swap) detail::swap_int16(s.data(), s.size());
    return detail::int16_volume(file, dims, std::move(s), affine, std::move(warnings));
  }
  std::size_t lead = 0;
  std::unique_ptr<unsigned char[]> raw;
  if (whole) {
    lead = static_cast<std::size_t>(offset);
    raw = std::make_unique_for_overwrite<unsigned char[]>(lead + volume_bytes);
    detail::advise_huge_pages(raw.get(), lead + volume_bytes);
    if (!inflate_whole(data, raw.get(), lead + volume_bytes)) lead = 0, raw.reset();
  }
  if (!raw) {
    raw = std::make_unique_for_overwrite<unsigned char[]>(volume_bytes);
    detail::advise_huge_pages(raw.get(), volume_bytes);
    gz_read_exactly(data, start, raw.get(), volume_bytes, progress);
  }
  return detail::decode_volume(file, dims, type, swap, slope, inter,
                               detail::memory_source(raw.get() + lead), affine, policy,
                               std::move(warnings), progress);
}

}  // namespace

namespace {

// Everything the header says (steps 1 to 4), with the files opened once,
// inside the root: header and samples come from these descriptors, whatever
// happens to the names meanwhile. No sample is read.
struct Header {
  std::optional<InputFile> header, pair_data;
  RawHeader raw;
  NimPtr nim;
  Scalar type = Scalar::I16;
  std::array<std::int64_t, 3> dims{0, 0, 0};
  Mat4 affine = Mat4::identity();
  std::int64_t pick = 0, volumes = 1;
  bool swap = false;
  double slope = 1, inter = 0;
  std::vector<std::string> warnings;

  const InputFile& data() const { return pair_data ? *pair_data : *header; }
};

Header read_header(const std::filesystem::path& path, const LoadOptions& options) {
  const std::string file = path.string();
  nifti_set_debug_level(0);  // errors are reported through IoError instead
  Header h;
  h.header.emplace(open_header(path, options.root));
  const std::string hdr_file = h.header->path().string();
  note_read(options, h.header->path());
  h.raw = check_raw_header(*h.header);
  check_dims_and_type(h.raw, hdr_file);
  h.nim.reset(nim_of(h.raw, hdr_file));
  if (!h.nim) throw IoError(file, "niftilib could not read the header");
  if (!h.raw.one_file) {
    h.pair_data = open_sibling(h.header->path(), "img", options.root);
    if (!h.pair_data) throw IoError(hdr_file, "no .img file with the samples found next to this header");
  }
  h.type = scalar_of(h.nim->datatype, file);
  h.dims = {h.nim->nx, h.nim->ny, h.nim->nz};
  h.affine = choose_affine(*h.nim, h.dims, h.warnings);
  h.pick = pick_volume(*h.nim, options.volume_index, file, h.warnings);
  for (int a = 4; a <= 7; ++a)
    if (h.nim->dim[0] >= a) h.volumes *= std::max<std::int64_t>(1, h.nim->dim[a]);
  h.swap = h.nim->byteorder != nifti_short_order();
  std::tie(h.slope, h.inter) = rescale_of(*h.nim);
  return h;
}

std::string description_of(const nifti_image& nim) {
  return std::string(nim.descrip, strnlen(nim.descrip, sizeof nim.descrip));
}

}  // namespace

Volume load_nifti(const std::filesystem::path& path, const LoadOptions& options) {
  report(options.progress, 0.0, "reading NIfTI header");
  Header h = read_header(path, options);
  if (h.pair_data) note_read(options, h.pair_data->path());
  check_sizes(h.raw, h.header->path().string(), h.data(), h.nim->iname_offset);
  // The header's upper bound of what the samples take, before they are allocated.
  reserve_samples(options, h.dims, detail::header_sample_type(h.type, h.slope, h.inter));
  report(options.progress, 0.1, "reading NIfTI samples");
  Volume v = read_samples(h.data(), path.string(), h.nim->iname_offset, h.pick, h.volumes, h.type, h.swap, h.slope,
                          h.inter, h.dims, h.affine, options.non_finite, std::move(h.warnings), options.progress);
  v.series_description = description_of(*h.nim);
  report(options.progress, 1.0, "done");
  return v;
}

SeriesInfo describe_nifti(const std::filesystem::path& path, const LoadOptions& options) {
  Header h = read_header(path, options);
  SeriesInfo s;
  s.dims = h.dims;
  s.affine = h.affine;
  s.spacing = {length(h.affine.column(0)), length(h.affine.column(1)), length(h.affine.column(2))};
  s.description = description_of(*h.nim);
  s.type = detail::header_sample_type(h.type, h.slope, h.inter);
  s.warnings = std::move(h.warnings);
  try {  // an uncompressed file too short for its samples (a stat, no read)
    check_sizes(h.raw, h.header->path().string(), h.data(), h.nim->iname_offset);
  } catch (const IoError& e) {
    s.problems.push_back(e.what());
  }
  return s;
}

namespace {

bool float_exact(double x) { return static_cast<double>(static_cast<float>(x)) == x; }

// True when the affine's first three columns are mutually orthogonal, so a
// qform (rotation, spacing, qfac) can represent it.
bool orthogonal_columns(const Mat4& m) {
  for (int a = 0; a < 3; ++a)
    for (int b = a + 1; b < 3; ++b) {
      const Vec3 ca = m.column(a), cb = m.column(b);
      if (std::abs(dot(ca, cb)) > 1e-9 * length(ca) * length(cb)) return false;
    }
  return true;
}

// NIfTI-1 when its float32 srow and int16 dims hold the volume exactly,
// NIfTI-2 (double srow, int64 dims) otherwise.
bool needs_nifti2(const Volume& v, const Mat4& ras) {
  for (int a = 0; a < 3; ++a)
    if (v.dims[a] > 32767) return true;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c)
      if (!float_exact(ras(r, c))) return true;
  return false;
}

// Fills the geometry of nim: sform (code 1, scanner) always; qform (code 1)
// unless the affine is sheared, which only the sform can hold.
void set_geometry(nifti_image& nim, const Mat4& ras, const Vec3& spacing) {
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) nim.sto_xyz.m[r][c] = ras(r, c);
  nim.sform_code = NIFTI_XFORM_SCANNER_ANAT;
  for (int a = 0; a < 3; ++a) nim.pixdim[a + 1] = spacing[a];
  nim.dx = spacing.x, nim.dy = spacing.y, nim.dz = spacing.z;
  nim.xyz_units = NIFTI_UNITS_MM;
  if (!orthogonal_columns(ras)) {
    nim.qform_code = NIFTI_XFORM_UNKNOWN;
    return;
  }
  double dx = 0, dy = 0, dz = 0;
  nifti_dmat44_to_quatern(nim.sto_xyz, &nim.quatern_b, &nim.quatern_c, &nim.quatern_d,
                          &nim.qoffset_x, &nim.qoffset_y, &nim.qoffset_z, &dx, &dy, &dz, &nim.qfac);
  nim.qform_code = NIFTI_XFORM_SCANNER_ANAT;
  nim.qto_xyz = nifti_quatern_to_dmat44(nim.quatern_b, nim.quatern_c, nim.quatern_d, nim.qoffset_x,
                                        nim.qoffset_y, nim.qoffset_z, dx, dy, dz, nim.qfac);
  nim.pixdim[0] = nim.qfac;
}

// The header bytes niftilib makes from nim (NIfTI-1: 348, NIfTI-2: 540),
// followed by the 4-byte "no extensions" flag.
std::string header_bytes(const nifti_image& nim, bool nifti2, const std::string& file) {
  std::string out;
  if (nifti2) {
    nifti_2_header h;
    if (nifti_convert_nim2n2hdr(&nim, &h) != 0) throw IoError(file, "cannot build a NIfTI-2 header");
    out.assign(reinterpret_cast<const char*>(&h), sizeof h);
    out.replace(8, 4, "\r\n\032\n", 4);  // the rest of the NIfTI-2 magic
  } else {
    nifti_1_header h;
    if (nifti_convert_nim2n1hdr(&nim, &h) != 0) throw IoError(file, "cannot build a NIfTI-1 header");
    out.assign(reinterpret_cast<const char*>(&h), sizeof h);
  }
  out.append(4, '\0');
  return out;
}

}  // namespace

void save_nifti(const Volume& volume, const std::filesystem::path& path) {
  const std::string file = path.string();
  try {
    volume.validate();
  } catch (const std::invalid_argument& e) {
    throw IoError(file, std::string("cannot write an invalid volume: ") + e.what());
  }
  std::string lower = path.filename().string();
  std::transform(lower.begin(), lower.end(), lower.begin(), ::tolower);
  const bool gzip = lower.ends_with(".nii.gz");
  if (!gzip && !lower.ends_with(".nii")) throw IoError(file, "NIfTI output must end in .nii or .nii.gz");

  // LPS back to RAS: negate the first two rows again.
  const Mat4 ras = flip_xy(volume.affine);
  const bool nifti2 = needs_nifti2(volume, ras);
  const std::int64_t dims[8] = {3, volume.dims[0], volume.dims[1], volume.dims[2], 1, 1, 1, 1};
  const int datatype = volume.type() == SampleType::Int16 ? DT_INT16 : DT_FLOAT32;
  NimPtr nim(nifti_make_new_nim(dims, datatype, 0));
  if (!nim) throw IoError(file, "niftilib could not make a header");
  nim->nifti_type = nifti2 ? NIFTI_FTYPE_NIFTI2_1 : NIFTI_FTYPE_NIFTI1_1;
  nim->iname_offset = nifti2 ? 544 : 352;
  nim->scl_slope = 1;
  nim->scl_inter = 0;
  set_geometry(*nim, ras, volume.spacing());
  const std::string desc = volume.series_description.substr(0, sizeof nim->descrip - 1);
  std::memcpy(nim->descrip, desc.c_str(), desc.size() + 1);
  const std::string header = header_bytes(*nim, nifti2, file);

  detail::write_atomically(path, [&](const fs::path& tmp) {
    detail::OutputFile out(tmp, gzip, file);
    out.write(header.data(), header.size());
    out.write(detail::sample_bytes(volume), detail::sample_byte_count(volume));
    out.close();
  });
}

}  // namespace isocast
