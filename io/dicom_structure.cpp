// The structure pre-scan of one DICOM file (io/dicom_file.h
// check_structure), before DCMTK parses it.
#include "io/dicom_file.h"

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dctag.h>
#include <zlib.h>

#include <algorithm>
#include <cctype>
#include <cstring>
#include <fstream>

#include "io/dicom_file_parts.h"
#include "io/error.h"
#include "io/file_access.h"

namespace isocast::dicom {

using namespace parts;

namespace {

// --- Structure pre-scan ----------------------------------------------------
//
// DCMTK 3.6.7 parses nested sequences recursively with no depth limit (a
// 20,000-deep sequence overflows the stack) and has no nesting cap to set.
// So before DCMTK sees a file, this walks its element headers (tag, VR,
// length) the way a DICOM parser must (PS3.5 ch. 7: explicit/implicit VR,
// little/big endian, items and delimiters, encapsulated fragments), skips
// every value, and refuses: sequences nested deeper than kMaxSequenceDepth,
// a Value Length beyond the end of the file or of its enclosing item, an
// undefined-length sequence or item with no delimiter before the end of the
// file, and headers that are not DICOM (an invalid explicit VR, a non-item
// tag inside a sequence). Deflated datasets are inflated on the fly (zlib).

// Real files nest sequences a handful of levels deep (enhanced MR: 4).
constexpr int kMaxSequenceDepth = 64;
constexpr std::uint32_t kUndefined = 0xFFFFFFFFu;
// A deflated dataset may inflate to at most this many times its compressed
// bytes (plus kInflateAllowedBytes): DCMTK cannot leave a value of a
// deflated stream on disk, so it allocates every element as it reads it,
// and deflate reaches 1032:1 on constant bytes (a "deflate bomb"). Real
// deflated datasets (mostly structured reports) inflate 2-20:1.
constexpr std::uint64_t kMaxInflateRatio = 128;
constexpr std::uint64_t kInflateAllowedBytes = 1u << 20;

struct StructureError {
  std::string what;
};

// Bytes of a file, or of its inflated deflated dataset, read forwards.
class ByteSource {
 public:
  virtual ~ByteSource() = default;
  // Reads exactly n bytes; false at the end of the data.
  virtual bool read(std::uint8_t* out, std::size_t n) = 0;
  // Skips n bytes; false when fewer are left.
  virtual bool skip(std::uint64_t n) = 0;
  // Bytes left when known (a file), else nullopt (a deflated stream).
  virtual std::optional<std::uint64_t> left() const = 0;
  // After a failed read: true when the data simply ended (a file, or a
  // deflate stream that reached its end marker), false when it is corrupt.
  virtual bool ended_cleanly() const { return true; }
  std::uint64_t pos = 0;
};

class FileSource : public ByteSource {
 public:
  FileSource(const std::filesystem::path& p, std::uint64_t size) : in_(p, std::ios::binary), size_(size) {}
  bool ok() const { return static_cast<bool>(in_); }
  bool read(std::uint8_t* out, std::size_t n) override {
    if (n > size_ - pos || !in_.read(reinterpret_cast<char*>(out), static_cast<std::streamsize>(n))) return false;
    pos += n;
    return true;
  }
  bool skip(std::uint64_t n) override {
    if (n > size_ - pos) return false;
    pos += n;
    in_.seekg(static_cast<std::streamoff>(pos));
    return static_cast<bool>(in_);
  }
  std::optional<std::uint64_t> left() const override { return size_ - pos; }
  void seek(std::uint64_t at) {
    pos = at;
    in_.seekg(static_cast<std::streamoff>(at));
  }

 private:
  std::ifstream in_;
  std::uint64_t size_;
};

// A raw deflate stream (PS3.5 A.5) after `offset` bytes of a file of
// `size` bytes; refuses to inflate past kMaxInflateRatio.
class InflateSource : public ByteSource {
 public:
  InflateSource(const std::filesystem::path& p, std::uint64_t offset, std::uint64_t size)
      : in_(p, std::ios::binary), compressed_(size - std::min(offset, size)),
        limit_(kMaxInflateRatio * compressed_ + kInflateAllowedBytes) {
    in_.seekg(static_cast<std::streamoff>(offset));
    ok_ = in_ && inflateInit2(&z_, -MAX_WBITS) == Z_OK;
  }
  ~InflateSource() override {
    if (ok_) inflateEnd(&z_);
  }
  bool read(std::uint8_t* out, std::size_t n) override {
    if (!ok_) return false;
    if (n > limit_ - std::min(pos, limit_))
      throw StructureError{"the deflated dataset inflates to more than " + std::to_string(limit_) + " bytes from " +
                           std::to_string(compressed_) + " (more than " + std::to_string(kMaxInflateRatio) +
                           ":1): refused as implausible"};
    z_.next_out = out;
    z_.avail_out = static_cast<uInt>(n);
    while (z_.avail_out > 0) {
      if (z_.avail_in == 0 && !refill()) return false;
      const int rc = inflate(&z_, Z_NO_FLUSH);
      if (rc == Z_STREAM_END) {
        ended_ = true;
        if (z_.avail_out > 0) return false;
        break;
      }
      if (rc != Z_OK && rc != Z_BUF_ERROR) return false;  // corrupt: not ended_
      if (rc == Z_BUF_ERROR && z_.avail_in == 0 && !refill()) return false;
    }
    pos += n;
    return true;
  }
  bool skip(std::uint64_t n) override {
    std::uint8_t sink[4096];
    for (; n > 0;) {
      const std::size_t k = static_cast<std::size_t>(std::min<std::uint64_t>(n, sizeof sink));
      if (!read(sink, k)) return false;
      n -= k;
    }
    return true;
  }
  std::optional<std::uint64_t> left() const override { return std::nullopt; }
  bool ended_cleanly() const override { return ended_; }

 private:
  bool refill() {
    in_.read(reinterpret_cast<char*>(buf_), sizeof buf_);
    const std::streamsize got = in_.gcount();
    if (got <= 0) return false;
    z_.next_in = buf_;
    z_.avail_in = static_cast<uInt>(got);
    return true;
  }
  std::ifstream in_;
  z_stream z_{};
  std::uint8_t buf_[16384];
  std::uint64_t compressed_, limit_;
  bool ok_ = false;
  bool ended_ = false;  // Z_STREAM_END seen
};


// "PixelData (7FE0,0010)", or "(0009,1001)" for a tag the dictionary lacks.
std::string tag_text(std::uint16_t g, std::uint16_t e) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "(%04X,%04X)", g, e);
  DcmTag tag(g, e);
  const char* name = tag.getTagName();
  if (g == 0xFFFE || !name || std::strcmp(name, DcmTag_ERROR_TagName) == 0) return buf;
  return std::string(name) + " " + buf;
}

// Explicit VR: the VRs with a 2-byte length (PS3.5 7.1.2); every other VR,
// including unknown ones (as DCMTK reads them), has 2 reserved bytes and a
// 4-byte length.
bool uses_long_length(const char* vr) {
  static constexpr const char* kShort[] = {"AE", "AS", "AT", "CS", "DA", "DS", "DT", "FL", "FD", "IS", "LO",
                                           "LT", "PN", "SH", "SL", "SS", "ST", "TM", "UI", "UL", "US"};
  return std::none_of(std::begin(kShort), std::end(kShort), [&](const char* v) { return v[0] == vr[0] && v[1] == vr[1]; });
}

class StructureWalker {
 public:
  StructureWalker(ByteSource& src, Syntax syntax, PixelLocation* pixels = nullptr)
      : src_(src), syntax_(syntax), pixels_(pixels) {}

  // Walks elements until `end` (defined length) or an item delimiter /
  // the end of the data (undefined; `top` allows the end of the data).
  void elements(std::optional<std::uint64_t> end, int depth, bool top) {
    while (!end || src_.pos < *end) {
      ElementHeader h;
      if (!read_tag(h)) {
        if (top && !end && src_.ended_cleanly()) return;  // the end of the file ends the dataset
        if (!src_.ended_cleanly()) fail("the deflated dataset is corrupt (zlib cannot inflate it)");
        fail("the file ends inside an item with undefined length (no item delimiter)");
      }
      if (h.group == 0xFFFE) {
        read_u32(h.length);
        if (h.element == 0xE00D && !end && !top) return;  // item delimitation
        fail("unexpected " + tag_text(h.group, h.element) + " at byte " + std::to_string(src_.pos - 8));
      }
      read_vr_and_length(h);
      if (top && pixels_ && h.group == 0x7FE0 && h.element == 0x0010 && h.length != kUndefined) {
        ++pixels_->found;
        pixels_->offset = src_.pos;
        pixels_->length = h.length;
      }
      value(h, end, depth);
    }
    if (src_.pos != *end) fail("an element runs past the end of its item");
  }

 private:
  [[noreturn]] void fail(const std::string& what) { throw StructureError{what}; }

  std::uint16_t u16(const std::uint8_t* b) const {
    return syntax_ == Syntax::ExplicitBig ? std::uint16_t(b[0] << 8 | b[1]) : std::uint16_t(b[1] << 8 | b[0]);
  }
  std::uint32_t u32(const std::uint8_t* b) const {
    return syntax_ == Syntax::ExplicitBig ? std::uint32_t(b[0]) << 24 | std::uint32_t(b[1]) << 16 | std::uint32_t(b[2]) << 8 | b[3]
                                          : std::uint32_t(b[3]) << 24 | std::uint32_t(b[2]) << 16 | std::uint32_t(b[1]) << 8 | b[0];
  }
  bool read_tag(ElementHeader& h) {
    std::uint8_t b[4];
    if (!src_.read(b, 4)) return false;
    h.group = u16(b);
    h.element = u16(b + 2);
    return true;
  }
  void read_u32(std::uint32_t& v) {
    std::uint8_t b[4];
    if (!src_.read(b, 4)) fail("the file ends inside the header of " + tag_text(0xFFFE, 0));
    v = u32(b);
  }
  static bool long_length_vr(const char* vr) { return uses_long_length(vr); }
  void read_vr_and_length(ElementHeader& h) {
    const std::string where = tag_text(h.group, h.element);
    std::uint8_t b[4];
    if (!src_.read(b, 4)) fail("the file ends inside the header of " + where);
    if (syntax_ == Syntax::ImplicitLittle) {
      h.length = u32(b);
      return;
    }
    h.vr[0] = static_cast<char>(b[0]);
    h.vr[1] = static_cast<char>(b[1]);
    if (!std::isupper(b[0]) || !std::isupper(b[1])) fail("invalid VR bytes in the header of " + where);
    if (!long_length_vr(h.vr)) {
      h.length = u16(b + 2);
      return;
    }
    read_u32(h.length);
  }
  bool is_sequence(const ElementHeader& h) const {
    if (syntax_ != Syntax::ImplicitLittle) return h.vr[0] == 'S' && h.vr[1] == 'Q';
    if (h.length == kUndefined) return !(h.group == 0x7FE0 && h.element == 0x0010);
    return DcmTag(h.group, h.element).getEVR() == EVR_SQ;  // the data dictionary
  }
  // Checks a defined length against what is left of the item and the file.
  void check_length(const ElementHeader& h, std::optional<std::uint64_t> end) {
    const auto left = src_.left();
    if (left && h.length > *left)
      fail("Value Length " + std::to_string(h.length) + " of " + tag_text(h.group, h.element) + " exceeds the " +
           std::to_string(*left) + " bytes left in the file");
    if (end && src_.pos + h.length > *end)
      fail("Value Length " + std::to_string(h.length) + " of " + tag_text(h.group, h.element) +
           " runs past the end of its item");
  }
  void value(const ElementHeader& h, std::optional<std::uint64_t> end, int depth) {
    const bool un = syntax_ != Syntax::ImplicitLittle && h.vr[0] == 'U' && h.vr[1] == 'N';
    if (h.length == kUndefined) {
      if (h.group == 0x7FE0 && h.element == 0x0010) return fragments();
      if (!is_sequence(h) && !un)
        fail("undefined length on " + tag_text(h.group, h.element) + ", which is not a sequence");
      // CP-246: an undefined-length UN holds an implicit little endian sequence.
      if (un) {
        StructureWalker inner(src_, Syntax::ImplicitLittle);
        return inner.items(std::nullopt, depth + 1, h);
      }
      return items(std::nullopt, depth + 1, h);
    }
    check_length(h, end);
    if (is_sequence(h)) return items(src_.pos + h.length, depth + 1, h);
    if (!src_.skip(h.length)) fail("the file ends inside the value of " + tag_text(h.group, h.element));
  }
  // The items of a sequence, to `end` or its sequence delimiter.
  void items(std::optional<std::uint64_t> end, int depth, const ElementHeader& sq) {
    if (depth > kMaxSequenceDepth)
      fail("sequences nested more than " + std::to_string(kMaxSequenceDepth) + " deep (at " +
           tag_text(sq.group, sq.element) + ")");
    while (!end || src_.pos < *end) {
      ElementHeader h;
      if (!read_tag(h))
        fail("the file ends inside sequence " + tag_text(sq.group, sq.element) +
             " with undefined length (no sequence delimiter)");
      read_u32(h.length);
      if (h.group == 0xFFFE && h.element == 0xE0DD && !end) return;  // sequence delimitation
      if (h.group != 0xFFFE || h.element != 0xE000)
        fail("sequence " + tag_text(sq.group, sq.element) + " holds " + tag_text(h.group, h.element) +
             " where an item belongs");
      if (h.length == kUndefined) {
        elements(std::nullopt, depth, false);
      } else {
        check_length(h, end);
        elements(src_.pos + h.length, depth, false);
      }
    }
    if (src_.pos != *end) fail("an item runs past the end of sequence " + tag_text(sq.group, sq.element));
  }
  // Encapsulated pixel data: items of defined length, then a delimiter.
  void fragments() {
    for (;;) {
      ElementHeader h;
      if (!read_tag(h)) fail("the file ends inside encapsulated PixelData (7FE0,0010) (no sequence delimiter)");
      read_u32(h.length);
      if (h.group == 0xFFFE && h.element == 0xE0DD) return;
      if (h.group != 0xFFFE || h.element != 0xE000 || h.length == kUndefined)
        fail("encapsulated PixelData (7FE0,0010) holds " + tag_text(h.group, h.element) + " where a fragment belongs");
      check_length(h, std::nullopt);
      if (!src_.skip(h.length)) fail("the file ends inside a PixelData (7FE0,0010) fragment");
    }
  }

  ByteSource& src_;
  Syntax syntax_;
  PixelLocation* pixels_;
};

// The dataset's encoding for a transfer syntax UID (PS3.5 A.1 to A.5);
// every encapsulated syntax is explicit VR little endian.
Syntax syntax_of(const std::string& uid, bool* deflated) {
  *deflated = uid == "1.2.840.10008.1.2.1.99";
  if (uid == "1.2.840.10008.1.2") return Syntax::ImplicitLittle;
  if (uid == "1.2.840.10008.1.2.2") return Syntax::ExplicitBig;
  return Syntax::ExplicitLittle;
}

// The file meta group (explicit VR little endian, PS3.10 7.1): returns the
// transfer syntax UID and leaves `src` at the first element after the group.
std::optional<std::string> walk_meta(FileSource& src) {
  std::optional<std::string> xfer;
  for (;;) {
    const std::uint64_t at = src.pos;
    std::uint8_t b[8];
    if (!src.read(b, 8)) throw StructureError{"the file ends inside the file meta information"};
    const std::uint16_t group = std::uint16_t(b[1] << 8 | b[0]), element = std::uint16_t(b[3] << 8 | b[2]);
    if (group != 0x0002) {
      src.seek(at);
      return xfer;
    }
    if (!std::isupper(b[4]) || !std::isupper(b[5]))
      throw StructureError{"invalid VR bytes in the header of " + tag_text(group, element)};
    std::uint32_t length = std::uint32_t(b[7] << 8 | b[6]);
    const char vr[2] = {static_cast<char>(b[4]), static_cast<char>(b[5])};
    if (uses_long_length(vr)) {
      std::uint8_t l[4];
      if (!src.read(l, 4)) throw StructureError{"the file ends inside the file meta information"};
      length = std::uint32_t(l[3]) << 24 | std::uint32_t(l[2]) << 16 | std::uint32_t(l[1]) << 8 | l[0];
    }
    if (length > *src.left())
      throw StructureError{"Value Length " + std::to_string(length) + " of " + tag_text(group, element) +
                           " exceeds the " + std::to_string(*src.left()) + " bytes left in the file"};
    if (element == 0x0010 && length <= 64) {
      std::string uid(length, '\0');
      src.read(reinterpret_cast<std::uint8_t*>(uid.data()), length);
      while (!uid.empty() && (uid.back() == '\0' || uid.back() == ' ')) uid.pop_back();
      xfer = uid;
    } else {
      src.skip(length);
    }
  }
}

// A dataset without file meta information: explicit when the bytes after
// the first tag read as a VR, big endian when the first group does.
Syntax guess_syntax(FileSource& src) {
  std::uint8_t b[6];
  const std::uint64_t at = src.pos;
  if (!src.read(b, 6)) return Syntax::ImplicitLittle;
  src.seek(at);
  const bool explicit_vr = std::isupper(b[4]) && std::isupper(b[5]);
  const std::uint16_t little = std::uint16_t(b[1] << 8 | b[0]), big = std::uint16_t(b[0] << 8 | b[1]);
  if (explicit_vr && big < little && big <= 0x0008) return Syntax::ExplicitBig;
  return explicit_vr ? Syntax::ExplicitLittle : Syntax::ImplicitLittle;
}

}  // namespace

namespace parts {

// check_structure of an open file (read through its /proc/self/fd name).
std::string check_open_structure(const InputFile& input, PixelScan* scan) {
  initialise_dcmtk();  // the data dictionary tells implicit-VR sequences
  const std::string path = input.name_for_libraries();
  FileSource file(path, input.size());
  if (!file.ok()) return "cannot be opened";
  try {
    const bool part10 = has_dicm_magic(path);
    file.skip(part10 ? 132 : 0);
    const auto xfer = part10 ? walk_meta(file) : std::nullopt;
    bool deflated = false;
    const Syntax syntax = xfer ? syntax_of(*xfer, &deflated) : guess_syntax(file);
    if (scan) scan->syntax = syntax, scan->deflated = deflated;
    if (deflated) {
      InflateSource inflated(path, file.pos, input.size());
      StructureWalker(inflated, syntax).elements(std::nullopt, 0, true);
    } else {
      StructureWalker(file, syntax, scan ? &scan->where : nullptr).elements(std::nullopt, 0, true);
    }
  } catch (const StructureError& e) {
    return e.what;
  }
  return {};
}

}  // namespace parts

std::string check_structure(const std::filesystem::path& path) {
  try {
    return check_open_structure(open_input(path, nullptr));
  } catch (const IoError& e) {
    return std::string("cannot be read: ") + e.what();
  }
}

}  // namespace isocast::dicom
