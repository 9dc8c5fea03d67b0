// NRRD reader and writer. The header parser is our own (the format is a
// short list of "field: value" lines, teem's NRRD0005 specification).
#include "io/nrrd.h"

#include <zlib.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <sstream>

#include "io/error.h"
#include "io/file_access.h"
#include "io/load_samples.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;
using detail::Scalar;

enum class Encoding { Raw, Gzip, Ascii };

// Everything the header says that the loader uses.
struct Header {
  std::string file;  // the header's path, for messages
  InputFile input;   // the header, open (attached data is read from it)
  const InputRoot* root = nullptr;  // data files must resolve inside (null: anywhere)
  bool has_type = false;
  Scalar type = Scalar::U8;
  int dimension = 0;
  std::vector<std::int64_t> sizes;
  std::string endian;  // "", "little" or "big"
  Encoding encoding = Encoding::Raw;
  std::string space;  // "" when absent
  int space_dimension = 0;
  std::vector<std::optional<Vec3>> directions;  // per axis; nullopt = "none"
  std::optional<Vec3> origin;
  std::vector<double> spacings;
  std::vector<std::string> kinds;
  std::string content;
  std::vector<fs::path> data_files;  // empty: attached data
  int subdim = 0;                     // dimensions of the slab in each data file
  std::int64_t line_skip = 0;
  std::int64_t byte_skip = 0;
  std::streamoff attached_offset = 0;  // where attached data starts
  std::vector<std::string> warnings;
};

std::string trim(std::string s) {
  const auto ws = " \t\r\n";
  const auto b = s.find_first_not_of(ws);
  if (b == std::string::npos) return "";
  return s.substr(b, s.find_last_not_of(ws) - b + 1);
}

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

std::vector<std::string> split_ws(const std::string& s) {
  std::istringstream in(s);
  std::vector<std::string> out;
  for (std::string w; in >> w;) out.push_back(w);
  return out;
}

std::int64_t parse_int(const Header& h, const std::string& field, const std::string& text) {
  std::int64_t v = 0;
  const auto* end = text.data() + text.size();
  const auto r = std::from_chars(text.data(), end, v);
  if (r.ec != std::errc() || r.ptr != end)
    throw IoError(h.file, "field \"" + field + "\": \"" + text + "\" is not an integer");
  return v;
}

double parse_double(const Header& h, const std::string& field, const std::string& text) {
  std::string t = lower(text);
  if (t == "nan") return std::nan("");
  double v = 0;
  const auto* end = text.data() + text.size();
  const auto r = std::from_chars(text.data() + (text[0] == '+' ? 1 : 0), end, v);
  if (r.ec != std::errc() || r.ptr != end)
    throw IoError(h.file, "field \"" + field + "\": \"" + text + "\" is not a number");
  return v;
}

// "(x,y,z)" -> Vec3; "none" -> nullopt.
std::optional<Vec3> parse_vector(const Header& h, const std::string& field, std::string text) {
  if (lower(text) == "none") return std::nullopt;
  if (text.size() < 2 || text.front() != '(' || text.back() != ')')
    throw IoError(h.file, "field \"" + field + "\": \"" + text + "\" is not a vector like (x,y,z)");
  std::vector<std::string> parts;
  std::string cur;
  for (char c : text.substr(1, text.size() - 2)) {
    if (c == ',') parts.push_back(trim(cur)), cur.clear();
    else cur += c;
  }
  parts.push_back(trim(cur));
  if (parts.size() != 3)
    throw IoError(h.file, "field \"" + field + "\": \"" + text + "\" must have 3 components");
  return Vec3{parse_double(h, field, parts[0]), parse_double(h, field, parts[1]),
              parse_double(h, field, parts[2])};
}

// Vectors are separated by spaces, but a vector may contain spaces too.
std::vector<std::string> split_vectors(const std::string& s) {
  std::vector<std::string> out;
  std::string cur;
  int depth = 0;
  for (char c : s) {
    if (c == '(') ++depth;
    if (c == ')') --depth;
    if (depth == 0 && (c == ' ' || c == '\t')) {
      if (!cur.empty()) out.push_back(cur), cur.clear();
    } else {
      cur += c;
    }
  }
  if (!cur.empty()) out.push_back(cur);
  return out;
}

Scalar parse_type(const Header& h, const std::string& text) {
  static const std::map<std::string, Scalar> types = {
      {"signed char", Scalar::I8}, {"int8", Scalar::I8}, {"int8_t", Scalar::I8},
      {"uchar", Scalar::U8}, {"unsigned char", Scalar::U8}, {"uint8", Scalar::U8},
      {"uint8_t", Scalar::U8}, {"short", Scalar::I16}, {"short int", Scalar::I16},
      {"signed short", Scalar::I16}, {"signed short int", Scalar::I16}, {"int16", Scalar::I16},
      {"int16_t", Scalar::I16}, {"ushort", Scalar::U16}, {"unsigned short", Scalar::U16},
      {"unsigned short int", Scalar::U16}, {"uint16", Scalar::U16}, {"uint16_t", Scalar::U16},
      {"int", Scalar::I32}, {"signed int", Scalar::I32}, {"int32", Scalar::I32},
      {"int32_t", Scalar::I32}, {"uint", Scalar::U32}, {"unsigned int", Scalar::U32},
      {"uint32", Scalar::U32}, {"uint32_t", Scalar::U32}, {"longlong", Scalar::I64},
      {"long long", Scalar::I64}, {"long long int", Scalar::I64},
      {"signed long long", Scalar::I64}, {"signed long long int", Scalar::I64},
      {"int64", Scalar::I64}, {"int64_t", Scalar::I64}, {"ulonglong", Scalar::U64},
      {"unsigned long long", Scalar::U64}, {"unsigned long long int", Scalar::U64},
      {"uint64", Scalar::U64}, {"uint64_t", Scalar::U64}, {"float", Scalar::F32},
      {"double", Scalar::F64}};
  const auto it = types.find(lower(text));
  if (it == types.end()) throw IoError(h.file, "unsupported type \"" + text + "\"");
  return it->second;
}

Encoding parse_encoding(const Header& h, const std::string& text) {
  const std::string e = lower(text);
  if (e == "raw") return Encoding::Raw;
  if (e == "gzip" || e == "gz") return Encoding::Gzip;
  if (e == "ascii" || e == "text" || e == "txt") return Encoding::Ascii;
  throw IoError(h.file, "unsupported encoding \"" + text + "\" (raw, gzip or ascii)");
}

// A relative data file is looked up in the header's folder and must stay
// inside it, after resolving ".." and symlinks; absolute names are allowed.
// (With a root, read_chunk then opens either kind only inside the root.)
fs::path resolve_data_file(const Header& h, const std::string& name) {
  const fs::path p(name);
  if (p.is_absolute()) return p;
  std::error_code ec;
  const fs::path base = fs::canonical(fs::path(h.file).parent_path().empty()
                                          ? fs::path(".")
                                          : fs::path(h.file).parent_path(), ec);
  if (ec) throw IoError(h.file, "cannot resolve the header's folder: " + ec.message());
  const fs::path target = fs::weakly_canonical(base / p, ec);
  if (ec) throw IoError(h.file, "cannot resolve data file \"" + name + "\": " + ec.message());
  const fs::path rel = target.lexically_relative(base);
  if (rel.empty() || *rel.begin() == "..")
    throw IoError(h.file, "data file \"" + name +
                              "\" lies outside the header's folder (refused: relative data "
                              "files may not leave it)");
  return target;
}

// "pattern min max step": pattern holds exactly one %d-style conversion.
std::vector<std::string> expand_pattern(const Header& h, const std::string& pattern,
                                        std::int64_t min, std::int64_t max, std::int64_t step) {
  int conversions = 0;
  for (std::size_t i = 0; i < pattern.size(); ++i) {
    if (pattern[i] != '%') continue;
    if (i + 1 < pattern.size() && pattern[i + 1] == '%') { ++i; continue; }
    std::size_t j = i + 1;
    while (j < pattern.size() && std::strchr("0+- ", pattern[j])) ++j;
    while (j < pattern.size() && std::isdigit(static_cast<unsigned char>(pattern[j]))) ++j;
    if (j >= pattern.size() || !std::strchr("diu", pattern[j]))
      throw IoError(h.file, "data file pattern \"" + pattern + "\" may only use %d conversions");
    ++conversions;
    i = j;
  }
  if (conversions != 1)
    throw IoError(h.file, "data file pattern \"" + pattern + "\" needs exactly one %d");
  if (step == 0 || (max - min) / step < 0)
    throw IoError(h.file, "data file pattern range " + std::to_string(min) + " " +
                              std::to_string(max) + " " + std::to_string(step) + " is empty");
  std::vector<std::string> names;
  for (std::int64_t n = min; step > 0 ? n <= max : n >= max; n += step) {
    if (names.size() > 1000000) throw IoError(h.file, "data file pattern lists too many files");
    char buf[4096];
    const int len = std::snprintf(buf, sizeof buf, pattern.c_str(), static_cast<int>(n));
    if (len < 0 || len >= static_cast<int>(sizeof buf))
      throw IoError(h.file, "data file pattern \"" + pattern + "\" makes too long a name");
    names.emplace_back(buf);
  }
  return names;
}

// "data file: NAME", "data file: LIST [subdim]" (names follow, one a line)
// or "data file: pattern min max step [subdim]".
void parse_data_file(Header& h, const std::string& value, std::istream& in) {
  const auto w = split_ws(value);
  std::vector<std::string> names;
  if (!w.empty() && w[0] == "LIST") {
    if (w.size() > 1) h.subdim = static_cast<int>(parse_int(h, "data file", w[1]));
    for (std::string line; std::getline(in, line);)
      if (!trim(line).empty()) names.push_back(trim(line));
    if (names.empty()) throw IoError(h.file, "\"data file: LIST\" is followed by no file names");
  } else if (w.size() >= 4 && value.find('%') != std::string::npos) {
    names = expand_pattern(h, w[0], parse_int(h, "data file", w[1]), parse_int(h, "data file", w[2]),
                           parse_int(h, "data file", w[3]));
    if (w.size() > 4) h.subdim = static_cast<int>(parse_int(h, "data file", w[4]));
  } else {
    names.push_back(value);
  }
  for (const auto& n : names) h.data_files.push_back(resolve_data_file(h, n));
}

void parse_field(Header& h, const std::string& key, const std::string& value, std::istream& in) {
  const std::string k = lower(key);
  if (k == "type") h.type = parse_type(h, value), h.has_type = true;
  else if (k == "dimension") h.dimension = static_cast<int>(parse_int(h, key, value));
  else if (k == "sizes")
    for (const auto& s : split_ws(value)) h.sizes.push_back(parse_int(h, key, s));
  else if (k == "endian") h.endian = lower(value);
  else if (k == "encoding") h.encoding = parse_encoding(h, value);
  else if (k == "space") h.space = lower(value);
  else if (k == "space dimension") h.space_dimension = static_cast<int>(parse_int(h, key, value));
  else if (k == "space directions")
    for (const auto& s : split_vectors(value)) h.directions.push_back(parse_vector(h, key, s));
  else if (k == "space origin") h.origin = parse_vector(h, key, value);
  else if (k == "spacings")
    for (const auto& s : split_ws(value)) h.spacings.push_back(parse_double(h, key, s));
  else if (k == "kinds") h.kinds = split_ws(lower(value));
  else if (k == "content") h.content = value;
  else if (k == "line skip" || k == "lineskip") h.line_skip = parse_int(h, key, value);
  else if (k == "byte skip" || k == "byteskip") h.byte_skip = parse_int(h, key, value);
  else if (k == "data file" || k == "datafile") parse_data_file(h, value, in);
  // Other fields (units, centers, thicknesses, min/max, measurement frame,
  // labels, ...) do not change the samples or the geometry.
}

// Reads the header lines up to the blank line (attached) or the end.
Header parse_header(const fs::path& path, const InputRoot* root) {
  Header h;
  h.file = path.string();
  h.root = root;
  h.input = open_input(path, root);
  std::ifstream in(h.input.name_for_libraries(), std::ios::binary);
  if (!in) throw IoError(h.file, "cannot open: " + std::string(std::strerror(errno)));
  std::string line;
  std::getline(in, line);
  line = trim(line);
  if (line.size() != 8 || line.rfind("NRRD000", 0) != 0 || !std::isdigit(static_cast<unsigned char>(line[7])))
    throw IoError(h.file, "bad magic: not a NRRD file (first line must be NRRD0001..NRRD0005)");
  std::size_t header_bytes = line.size();
  while (std::getline(in, line)) {
    header_bytes += line.size() + 1;
    if (header_bytes > (std::size_t{16} << 20)) throw IoError(h.file, "header is too long (no blank line?)");
    const std::string t = trim(line);
    if (t.empty()) break;  // the data follows (attached)
    if (t[0] == '#') continue;
    if (t.find(":=") != std::string::npos) continue;  // key/value pair
    const auto colon = t.find(": ");
    if (colon == std::string::npos) {
      if (t.back() == ':') continue;  // empty field
      throw IoError(h.file, "malformed header line \"" + t.substr(0, 80) + "\"");
    }
    parse_field(h, trim(t.substr(0, colon)), trim(t.substr(colon + 2)), in);
  }
  h.attached_offset = in.eof() ? -1 : static_cast<std::streamoff>(in.tellg());
  return h;
}

void require_fields(Header& h) {
  if (!h.has_type) throw IoError(h.file, "required field \"type\" is missing");
  if (h.dimension == 0) throw IoError(h.file, "required field \"dimension\" is missing");
  if (h.dimension < 2 || h.dimension > 4)
    throw IoError(h.file, "dimension " + std::to_string(h.dimension) + " (2, 3 or 4 supported)");
  if (static_cast<int>(h.sizes.size()) != h.dimension)
    throw IoError(h.file, "\"sizes\" lists " + std::to_string(h.sizes.size()) +
                              " numbers but dimension is " + std::to_string(h.dimension));
  if (detail::scalar_size(h.type) > 1 && h.encoding != Encoding::Ascii && h.endian != "little" &&
      h.endian != "big")
    throw IoError(h.file, "\"endian: little\" or \"endian: big\" is required for multi-byte samples");
  if (h.data_files.empty() && h.attached_offset < 0)
    throw IoError(h.file, "no data: neither a \"data file\" field nor data after a blank line");
  if (!h.directions.empty() && static_cast<int>(h.directions.size()) != h.dimension)
    throw IoError(h.file, "\"space directions\" lists " + std::to_string(h.directions.size()) +
                              " entries but dimension is " + std::to_string(h.dimension));
}

// The axis that is not spatial in a 4D file: "none" in space directions,
// else a non-domain kind, else the last.
int non_spatial_axis(const Header& h) {
  if (h.dimension < 4) return -1;
  for (int a = 0; a < h.dimension && !h.directions.empty(); ++a)
    if (!h.directions[a]) return a;
  for (int a = 0; a < static_cast<int>(h.kinds.size()); ++a)
    if (h.kinds[a] != "domain" && h.kinds[a] != "space") return a;
  return h.dimension - 1;
}

// Sign flips that take the header's space to LPS.
Vec3 to_lps_signs(Header& h) {
  const std::string& s = h.space;
  if (s == "left-posterior-superior" || s == "lps") return {1, 1, 1};
  if (s == "right-anterior-superior" || s == "ras") return {-1, -1, 1};
  if (s == "left-anterior-superior" || s == "las") return {1, -1, 1};
  if (s == "scanner-xyz" || s == "3d-right-handed" || s == "3d-left-handed" || s.empty()) {
    h.warnings.push_back("space \"" + (s.empty() ? std::string("(space dimension 3)") : s) +
                         "\" is not anatomical: taken as LPS");
    return {1, 1, 1};
  }
  throw IoError(h.file, "unsupported space \"" + s + "\"");
}

// The affine: space directions and origin when there is a space, else
// diag(spacings) at the origin.
Mat4 affine_of(Header& h) {
  const int skip = non_spatial_axis(h);
  std::vector<int> axes;
  for (int a = 0; a < h.dimension; ++a)
    if (a != skip) axes.push_back(a);
  const bool has_space = !h.space.empty() || h.space_dimension > 0;
  if (has_space) {
    if (h.space_dimension != 0 && h.space_dimension != 3)
      throw IoError(h.file, "space dimension " + std::to_string(h.space_dimension) + " (3 supported)");
    if (h.directions.empty()) throw IoError(h.file, "\"space\" is given but \"space directions\" is missing");
    const Vec3 sign = to_lps_signs(h);
    auto lps = [&](const Vec3& v) { return Vec3{v.x * sign.x, v.y * sign.y, v.z * sign.z}; };
    Vec3 col[3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
    for (std::size_t n = 0; n < axes.size(); ++n) {
      if (!h.directions[axes[n]])
        throw IoError(h.file, "space direction of axis " + std::to_string(axes[n]) + " is \"none\"");
      col[n] = lps(*h.directions[axes[n]]);
    }
    if (axes.size() == 2) col[2] = normalize(cross(col[0], col[1]));
    return Mat4::from_columns(col[0], col[1], col[2], lps(h.origin.value_or(Vec3{})));
  }
  Mat4 m = Mat4::identity();
  for (std::size_t n = 0; n < axes.size(); ++n) {
    const double s = axes[n] < static_cast<int>(h.spacings.size()) ? h.spacings[axes[n]] : NAN;
    const bool ok = std::isfinite(s) && s != 0;
    if (!ok) h.warnings.push_back("no spacing for axis " + std::to_string(axes[n]) + ": 1 mm assumed");
    m(n, n) = ok ? std::abs(s) : 1.0;
  }
  if (h.spacings.empty()) h.warnings.push_back("no space information: axes taken as LPS");
  return m;
}

// Skips n lines of a stream.
void skip_lines(std::istream& in, std::int64_t n, const std::string& file) {
  for (std::int64_t i = 0; i < n; ++i) {
    in.ignore(std::numeric_limits<std::streamsize>::max(), '\n');
    if (!in) throw IoError(file, "fewer lines than \"line skip\" says");
  }
}

// Inflates a gzip (or zlib) stream into exactly out.size() bytes after
// skipping `skip` decompressed bytes.
void inflate_into(const std::string& compressed, std::int64_t skip, std::span<unsigned char> out,
                  const std::string& file) {
  z_stream z{};
  if (inflateInit2(&z, 15 + 32) != Z_OK) throw IoError(file, "zlib initialisation failed");
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(compressed.data()));
  z.avail_in = static_cast<uInt>(compressed.size());
  std::vector<unsigned char> sink(1 << 16);
  std::size_t produced = 0;
  int rc = Z_OK;
  while (produced < out.size()) {
    const bool skipping = skip > 0;
    unsigned char* dst = skipping ? sink.data() : out.data() + produced;
    const std::size_t room = skipping ? std::min<std::size_t>(sink.size(), skip)
                                      : std::min<std::size_t>(out.size() - produced, 1u << 30);
    z.next_out = dst;
    z.avail_out = static_cast<uInt>(room);
    rc = inflate(&z, Z_NO_FLUSH);
    const std::size_t got = room - z.avail_out;
    if (skipping) skip -= static_cast<std::int64_t>(got);
    else produced += got;
    if (rc == Z_STREAM_END && z.avail_in > 0 && produced < out.size()) {
      inflateReset(&z);  // a further gzip member
      continue;
    }
    if (rc == Z_STREAM_END || (rc != Z_OK && rc != Z_BUF_ERROR) || (got == 0 && z.avail_in == 0)) break;
  }
  inflateEnd(&z);
  if (rc != Z_OK && rc != Z_STREAM_END && rc != Z_BUF_ERROR)
    throw IoError(file, "corrupt gzip data (zlib error " + std::to_string(rc) + ")");
  if (produced < out.size())
    throw IoError(file, "size mismatch: gzip data inflates to " + std::to_string(produced) +
                            " bytes, " + std::to_string(out.size()) + " needed");
}

// Parses `count` whitespace-separated numbers as float64 samples.
void read_ascii(std::istream& in, std::span<unsigned char> out, std::size_t count,
                const std::string& file) {
  for (std::size_t n = 0; n < count; ++n) {
    double v;
    if (!(in >> v)) throw IoError(file, "size mismatch: ascii data holds only " + std::to_string(n) +
                                            " of " + std::to_string(count) + " samples");
    std::memcpy(out.data() + n * sizeof(double), &v, sizeof v);
  }
}

// Reads the bytes of one data file (or the attached data) into out.
// `data` null: the attached data, from the open header.
void read_chunk(Header& h, const fs::path* data, std::streamoff offset, std::size_t count,
                std::span<unsigned char> out) {
  const std::string name = data ? data->string() : h.file;
  std::optional<InputFile> file;
  if (data) {
    try {
      file = open_input_if_exists(*data, h.root);
    } catch (const IoError& e) {  // outside the root, a FIFO, ...
      throw IoError(h.file, std::string("data file ") + e.what());
    }
    if (!file) throw IoError(h.file, "data file " + name + " does not exist");
  }
  std::ifstream in((file ? *file : h.input).name_for_libraries(), std::ios::binary);
  if (!in) throw IoError(name, "cannot open data file: " + std::string(std::strerror(errno)));
  in.seekg(offset);
  skip_lines(in, h.line_skip, name);
  if (h.encoding == Encoding::Ascii) return read_ascii(in, out, count, name);
  if (h.encoding == Encoding::Gzip) {
    if (h.byte_skip < 0) throw IoError(h.file, "\"byte skip: -1\" is only allowed with raw encoding");
    const std::string compressed((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    return inflate_into(compressed, h.byte_skip, out, name);
  }
  const std::streamoff start = in.tellg();
  in.seekg(0, std::ios::end);
  const std::streamoff end = in.tellg();
  const std::streamoff need = static_cast<std::streamoff>(out.size());
  const std::streamoff at = h.byte_skip < 0 ? end - need : start + h.byte_skip;
  if (at < start || end - at < need)
    throw IoError(name, "size mismatch: " + std::to_string(std::max<std::streamoff>(0, end - at)) +
                            " bytes of data, " + std::to_string(need) + " needed");
  if (end - at > need)
    h.warnings.push_back(name + ": " + std::to_string(end - at - need) + " bytes after the data ignored");
  in.seekg(at);
  in.read(reinterpret_cast<char*>(out.data()), need);
  if (in.gcount() != need) throw IoError(name, "read failed");
}

// All samples of all data files, as bytes of h.type (float64 for ascii),
// read straight into dst (total samples).
void read_all(Header& h, std::int64_t total, const LoadOptions& options, unsigned char* dst) {
  const int bytes = h.encoding == Encoding::Ascii ? 8 : detail::scalar_size(h.type);
  const std::int64_t n = h.data_files.empty() ? 1 : static_cast<std::int64_t>(h.data_files.size());
  if (h.subdim != 0 && (h.subdim < 1 || h.subdim > h.dimension))
    throw IoError(h.file, "data file subdim " + std::to_string(h.subdim) + " is out of range");
  if (total % n != 0)
    throw IoError(h.file, "size mismatch: " + std::to_string(n) + " data files cannot split " +
                              std::to_string(total) + " samples evenly");
  const std::int64_t per_file = total / n;
  const std::size_t chunk = static_cast<std::size_t>(per_file * bytes);
  for (std::int64_t f = 0; f < n; ++f) {
    const std::streamoff offset = h.data_files.empty() ? h.attached_offset : 0;
    const fs::path* data = h.data_files.empty() ? nullptr : &h.data_files[f];
    note_read(options, data ? *data : fs::path(h.file));
    read_chunk(h, data, offset, static_cast<std::size_t>(per_file),
               std::span<unsigned char>(dst + f * chunk, chunk));
    report(options.progress, 0.05 + 0.8 * double(f + 1) / double(n), "reading NRRD data");
  }
}

// Keeps one volume of a 4D array: index `pick` along axis `skip`.
std::unique_ptr<unsigned char[]> select_volume(const unsigned char* all, const Header& h, int skip,
                                               std::int64_t pick, int bytes) {
  std::int64_t inner = 1, outer = 1;
  for (int a = 0; a < skip; ++a) inner *= h.sizes[a];
  for (int a = skip + 1; a < h.dimension; ++a) outer *= h.sizes[a];
  const std::int64_t n = h.sizes[skip];
  auto out = std::make_unique_for_overwrite<unsigned char[]>(static_cast<std::size_t>(inner * outer * bytes));
  for (std::int64_t o = 0; o < outer; ++o)
    std::memcpy(out.get() + o * inner * bytes, all + ((o * n + pick) * inner) * bytes,
                static_cast<std::size_t>(inner * bytes));
  return out;
}

// What the header says of the volume to load, no sample read: its sample
// count over every axis, dims, affine and which axis is not spatial.
struct Layout {
  int bytes = 0;
  std::int64_t total = 0;
  Mat4 affine = Mat4::identity();
  std::array<std::int64_t, 3> dims{1, 1, 1};
  int skip = -1;
  SampleType stored = SampleType::Int16;  // from the header: an upper bound of what a load stores
};

Layout layout_of(Header& h, const LoadOptions& options) {
  require_fields(h);
  Layout l;
  l.bytes = h.encoding == Encoding::Ascii ? 8 : detail::scalar_size(h.type);
  l.total = detail::checked_voxel_count(h.file, h.sizes, l.bytes);
  l.affine = affine_of(h);
  l.skip = non_spatial_axis(h);
  l.stored = h.encoding == Encoding::Ascii ? SampleType::Float32 : detail::header_sample_type(h.type, 1.0, 0.0);
  for (int a = 0, n = 0; a < h.dimension; ++a)
    if (a != l.skip) l.dims[n++] = h.sizes[a];
  if (l.skip >= 0) {
    if (options.volume_index < 0 || options.volume_index >= h.sizes[l.skip])
      throw IoError(h.file, "volume index " + std::to_string(options.volume_index) +
                                " out of range (file has " + std::to_string(h.sizes[l.skip]) + ")");
    h.warnings.push_back("4D file with " + std::to_string(h.sizes[l.skip]) + " volumes: loaded volume " +
                         std::to_string(options.volume_index));
  }
  return l;
}

}  // namespace

SeriesInfo describe_nrrd(const std::filesystem::path& path, const LoadOptions& options) {
  note_read(options, path);
  Header h = parse_header(path, options.root);
  const Layout l = layout_of(h, options);
  SeriesInfo s;
  s.dims = l.dims;
  s.affine = l.affine;
  s.spacing = {length(l.affine.column(0)), length(l.affine.column(1)), length(l.affine.column(2))};
  s.description = h.content;
  s.type = l.stored;
  s.warnings = std::move(h.warnings);
  return s;
}

Volume load_nrrd(const std::filesystem::path& path, const LoadOptions& options) {
  report(options.progress, 0.0, "reading NRRD header");
  note_read(options, path);
  Header h = parse_header(path, options.root);
  const Layout l = layout_of(h, options);
  const int bytes = l.bytes, skip = l.skip;
  const std::int64_t total = l.total;
  const Mat4& affine = l.affine;
  const std::array<std::int64_t, 3>& dims = l.dims;
  reserve_samples(options, dims, l.stored);  // before the samples are allocated
  const Scalar type = h.encoding == Encoding::Ascii ? Scalar::F64 : h.type;
  const bool swap = h.encoding != Encoding::Ascii && bytes > 1 &&
                    (h.endian == "little") != detail::host_is_little_endian();
  Volume v;
  if (skip < 0 && type == Scalar::I16) {
    // int16, one volume: read straight into the final buffer.
    auto s = detail::final_buffer<std::int16_t>(static_cast<std::size_t>(total));
    read_all(h, total, options, reinterpret_cast<unsigned char*>(s.data()));
    if (swap) detail::swap_int16(s.data(), s.size());
    v = detail::int16_volume(h.file, dims, std::move(s), affine, std::move(h.warnings));
  } else {
    // Decode: swap when the file's byte order is not the host's.
    auto data = std::make_unique_for_overwrite<unsigned char[]>(static_cast<std::size_t>(total * bytes));
    detail::advise_huge_pages(data.get(), static_cast<std::size_t>(total * bytes));
    read_all(h, total, options, data.get());
    if (skip >= 0) data = select_volume(data.get(), h, skip, options.volume_index, bytes);
    v = detail::decode_volume(h.file, dims, type, swap, 1.0, 0.0, detail::memory_source(data.get()),
                              affine, options.non_finite, std::move(h.warnings), options.progress);
  }
  v.series_description = h.content;
  report(options.progress, 1.0, "done");
  return v;
}

namespace {

std::string number(double x) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, x);  // shortest exact form
  return std::string(buf, r.ptr);
}

std::string vector_text(const Vec3& v) {
  std::string s = "(";
  s.append(number(v.x)).append(",").append(number(v.y)).append(",").append(number(v.z));
  return s.append(")");
}

// One header line of free text: no control characters.
std::string single_line(std::string s) {
  for (char& c : s)
    if (static_cast<unsigned char>(c) < 0x20) c = ' ';
  return s;
}

}  // namespace

void save_nrrd(const Volume& volume, const std::filesystem::path& path, NrrdEncoding encoding) {
  const std::string file = path.string();
  try {
    volume.validate();
  } catch (const std::invalid_argument& e) {
    throw IoError(file, std::string("cannot write an invalid volume: ") + e.what());
  }
  if (!lower(path.filename().string()).ends_with(".nrrd"))
    throw IoError(file, "NRRD output must end in .nrrd");
  const Mat4& m = volume.affine;
  std::ostringstream hdr;
  hdr << "NRRD0004\n# written by isocast\n"
      << "type: " << (volume.type() == SampleType::Int16 ? "int16" : "float") << "\n"
      << "dimension: 3\nspace: left-posterior-superior\n"
      << "sizes: " << volume.dims[0] << " " << volume.dims[1] << " " << volume.dims[2] << "\n"
      << "space directions: " << vector_text(m.column(0)) << " " << vector_text(m.column(1)) << " "
      << vector_text(m.column(2)) << "\n"
      << "kinds: domain domain domain\n"
      << "endian: " << (detail::host_is_little_endian() ? "little" : "big") << "\n"
      << "encoding: " << (encoding == NrrdEncoding::Gzip ? "gzip" : "raw") << "\n"
      << "space origin: " << vector_text(m.column(3)) << "\n";
  if (!volume.series_description.empty())
    hdr << "content: " << single_line(volume.series_description) << "\n";
  if (!volume.modality.empty()) hdr << "modality:=" << single_line(volume.modality) << "\n";
  hdr << "\n";
  const std::string header = hdr.str();

  detail::write_atomically(path, [&](const fs::path& tmp) {
    {
      detail::OutputFile out(tmp, false, file);
      out.write(header.data(), header.size());
      if (encoding == NrrdEncoding::Raw)
        out.write(detail::sample_bytes(volume), detail::sample_byte_count(volume));
      out.close();
    }
    if (encoding == NrrdEncoding::Gzip) {
      // The gzip member follows the header in the same file.
      gzFile gz = gzopen(tmp.c_str(), "ab6");
      if (!gz) throw IoError(file, "cannot append compressed data");
      const unsigned char* p = detail::sample_bytes(volume);
      std::size_t left = detail::sample_byte_count(volume);
      bool ok = true;
      while (ok && left > 0) {
        const unsigned chunk = static_cast<unsigned>(std::min<std::size_t>(left, 1u << 30));
        ok = gzwrite(gz, p, chunk) == static_cast<int>(chunk);
        p += chunk;
        left -= chunk;
      }
      if (gzclose(gz) != Z_OK || !ok) throw IoError(file, "write failed while compressing");
    }
  });
}

}  // namespace isocast
