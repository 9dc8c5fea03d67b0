// Decoding the frames of one DICOM file (io/dicom_file.h): native pixel
// data read directly, JPEG / JPEG-LS / RLE through DCMTK's codecs, JPEG
// 2000 through OpenJPEG, Siemens mosaics cut into tiles.
#include "io/dicom_file.h"

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdatset.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcpixel.h>
#include <dcmtk/dcmdata/dcpixseq.h>
#include <dcmtk/dcmdata/dcpxitem.h>
#include <dcmtk/dcmdata/dcxfer.h>
#include <openjpeg.h>

#include <algorithm>
#include <cstring>

#include "io/dicom_file_parts.h"
#include "io/dicom_tags.h"
#include "io/error.h"
#include "io/file_access.h"
#include "io/load_samples.h"

namespace isocast::dicom {

using namespace parts;

namespace {

void silent_opj(const char*, void*) {}

// --- JPEG 2000 through OpenJPEG ------------------------------------------

struct MemoryStream {
  const std::uint8_t* data;
  std::size_t size;
  std::size_t pos = 0;
};

OPJ_SIZE_T opj_read(void* buffer, OPJ_SIZE_T n, void* user) {
  auto* s = static_cast<MemoryStream*>(user);
  if (s->pos >= s->size) return static_cast<OPJ_SIZE_T>(-1);
  const std::size_t k = std::min<std::size_t>(n, s->size - s->pos);
  std::memcpy(buffer, s->data + s->pos, k);
  s->pos += k;
  return k;
}
OPJ_OFF_T opj_skip(OPJ_OFF_T n, void* user) {
  auto* s = static_cast<MemoryStream*>(user);
  const auto target = std::clamp<OPJ_OFF_T>(static_cast<OPJ_OFF_T>(s->pos) + n, 0, static_cast<OPJ_OFF_T>(s->size));
  const OPJ_OFF_T moved = target - static_cast<OPJ_OFF_T>(s->pos);
  s->pos = static_cast<std::size_t>(target);
  return moved;
}
OPJ_BOOL opj_seek(OPJ_OFF_T n, void* user) {
  auto* s = static_cast<MemoryStream*>(user);
  if (n < 0 || static_cast<std::size_t>(n) > s->size) return OPJ_FALSE;
  s->pos = static_cast<std::size_t>(n);
  return OPJ_TRUE;
}

bool is_j2k_syntax(const std::string& xfer) {
  return xfer == "1.2.840.10008.1.2.4.90" || xfer == "1.2.840.10008.1.2.4.91";
}

bool starts_codestream(const std::vector<std::uint8_t>& frag) {
  static constexpr std::uint8_t kSoc[4] = {0xFF, 0x4F, 0xFF, 0x51};
  static constexpr std::uint8_t kJp2[6] = {0x00, 0x00, 0x00, 0x0C, 0x6A, 0x50};
  return (frag.size() >= 4 && std::memcmp(frag.data(), kSoc, 4) == 0) ||
         (frag.size() >= 6 && std::memcmp(frag.data(), kJp2, 6) == 0);
}

// Decodes one J2K or JP2 codestream into rows * columns stored values.
void decode_j2k_frame(const FileInfo& f, const std::vector<std::uint8_t>& code, std::vector<std::int32_t>& out) {
  const bool jp2 = code.size() >= 4 && code[0] == 0 && code[1] == 0 && code[2] == 0;
  MemoryStream ms{code.data(), code.size()};
  opj_stream_t* stream = opj_stream_create(OPJ_J2K_STREAM_CHUNK_SIZE, OPJ_TRUE);
  opj_stream_set_user_data(stream, &ms, nullptr);
  opj_stream_set_user_data_length(stream, code.size());
  opj_stream_set_read_function(stream, opj_read);
  opj_stream_set_skip_function(stream, opj_skip);
  opj_stream_set_seek_function(stream, opj_seek);
  opj_codec_t* codec = opj_create_decompress(jp2 ? OPJ_CODEC_JP2 : OPJ_CODEC_J2K);
  opj_set_error_handler(codec, silent_opj, nullptr);
  opj_set_warning_handler(codec, silent_opj, nullptr);
  opj_set_info_handler(codec, silent_opj, nullptr);
  opj_dparameters_t params;
  opj_set_default_decoder_parameters(&params);
  opj_image_t* image = nullptr;
  const bool ok = opj_setup_decoder(codec, &params) && opj_read_header(stream, codec, &image) &&
                  opj_decode(codec, stream, image) && opj_end_decompress(codec, stream);
  std::string error;
  if (!ok || !image || image->numcomps < 1 || !image->comps[0].data)
    error = "JPEG 2000 codestream cannot be decoded";
  else if (image->comps[0].w != f.columns || image->comps[0].h != f.rows)
    error = "JPEG 2000 image is " + std::to_string(image->comps[0].w) + " x " + std::to_string(image->comps[0].h) +
            ", but Columns x Rows is " + std::to_string(f.columns) + " x " + std::to_string(f.rows);
  if (error.empty()) {
    const opj_image_comp_t& c = image->comps[0];
    out.assign(c.data, c.data + std::size_t(f.rows) * f.columns);
    // An unsigned codestream of signed data: reinterpret at its precision.
    if (!c.sgnd && f.pixel_representation == 1 && c.prec > 0 && c.prec < 32) {
      const std::int32_t sign = std::int32_t(1) << (c.prec - 1);
      for (auto& v : out)
        if (v & sign) v -= sign << 1;
    }
  }
  if (image) opj_image_destroy(image);
  opj_destroy_codec(codec);
  opj_stream_destroy(stream);
  if (!error.empty()) throw IoError(f.path.string(), describe_tag(Tag::PixelData) + ": " + error);
}

// Splits the fragments of an encapsulated pixel sequence into frames.
std::vector<std::vector<std::uint8_t>> j2k_frames(const FileInfo& f, DcmPixelSequence* seq) {
  std::vector<std::vector<std::uint8_t>> frags;
  for (unsigned long i = 1; i < seq->card(); ++i) {
    DcmPixelItem* item = nullptr;
    Uint8* data = nullptr;
    if (!seq->getItem(item, i).good() || !item) continue;
    const Uint32 len = item->getLength();
    if (len > 0 && item->getUint8Array(data).good() && data) frags.emplace_back(data, data + len);
  }
  if (frags.empty()) throw IoError(f.path.string(), describe_tag(Tag::PixelData) + " has no fragments");
  std::vector<std::vector<std::uint8_t>> frames;
  auto append = [&](const std::vector<std::uint8_t>& frag) {
    frames.back().insert(frames.back().end(), frag.begin(), frag.end());
  };
  if (f.frames == 1 || static_cast<std::int64_t>(frags.size()) == f.frames) {
    // One frame per fragment, or every fragment belongs to the only frame.
    for (std::size_t i = 0; i < frags.size(); ++i) {
      if (i == 0 || f.frames > 1) frames.emplace_back();
      append(frags[i]);
    }
  } else {
    // Several fragments per frame: a frame starts with a codestream marker.
    for (const auto& frag : frags) {
      if (frames.empty() || starts_codestream(frag)) frames.emplace_back();
      append(frag);
    }
  }
  if (static_cast<std::int64_t>(frames.size()) != f.frames)
    throw IoError(f.path.string(), describe_tag(Tag::PixelData) + " holds " + std::to_string(frames.size()) +
                                       " JPEG 2000 frames, NumberOfFrames is " + std::to_string(f.frames));
  return frames;
}

void decode_j2k(const FileInfo& f, DcmDataset* ds, DcmElement* el, std::span<const std::int64_t> wanted,
                const std::function<void(std::size_t, std::span<const std::int32_t>)>& sink) {
  auto* pixel = dynamic_cast<DcmPixelData*>(el);
  DcmPixelSequence* seq = nullptr;
  if (!pixel || !pixel->getEncapsulatedRepresentation(ds->getOriginalXfer(), nullptr, seq).good() || !seq)
    throw IoError(f.path.string(), describe_tag(Tag::PixelData) + " is not an encapsulated pixel sequence");
  const auto frames = j2k_frames(f, seq);
  std::vector<std::int32_t> values;
  for (std::size_t n = 0; n < wanted.size(); ++n) {
    decode_j2k_frame(f, frames[static_cast<std::size_t>(wanted[n])], values);
    sink(n, values);
  }
}

// --- Fragment checks before a decoder runs --------------------------------
//
// DCMTK's RLE and IJG JPEG decoders accept damaged fragments with at most a
// warning (a truncated JPEG decodes to grey, an RLE segment offset past the
// fragment is read as it comes), so the fragments are checked first.

struct Fragment {
  const Uint8* data;
  std::size_t size;
};

std::vector<Fragment> fragments_of(const FileInfo& f, DcmDataset* ds, DcmElement* el) {
  auto* pixel = dynamic_cast<DcmPixelData*>(el);
  DcmPixelSequence* seq = nullptr;
  if (!pixel || !pixel->getEncapsulatedRepresentation(ds->getOriginalXfer(), nullptr, seq).good() || !seq)
    throw IoError(f.path.string(), describe_tag(Tag::PixelData) + " is not an encapsulated pixel sequence");
  std::vector<Fragment> out;
  for (unsigned long i = 1; i < seq->card(); ++i) {  // item 0: the basic offset table
    DcmPixelItem* item = nullptr;
    Uint8* data = nullptr;
    if (seq->getItem(item, i).good() && item && item->getLength() > 0 && item->getUint8Array(data).good() && data)
      out.push_back({data, item->getLength()});
  }
  if (out.empty()) throw IoError(f.path.string(), describe_tag(Tag::PixelData) + " has no fragments");
  return out;
}

std::uint32_t le32(const Uint8* p) {
  return std::uint32_t(p[0]) | std::uint32_t(p[1]) << 8 | std::uint32_t(p[2]) << 16 | std::uint32_t(p[3]) << 24;
}

// RLE (PS3.5 G.2): one fragment a frame, starting with a 64-byte header of
// the segment count (one per byte of a sample) and 15 segment offsets,
// each inside the fragment and after the previous one.
void check_rle(const FileInfo& f, const std::vector<Fragment>& frags) {
  const std::string file = f.path.string();
  if (static_cast<std::int64_t>(frags.size()) != f.frames)
    throw IoError(file, describe_tag(Tag::PixelData) + " holds " + std::to_string(frags.size()) +
                            " RLE fragments, NumberOfFrames is " + std::to_string(f.frames));
  const std::uint32_t segments = std::uint32_t(f.samples_per_pixel) * (f.bits_allocated / 8u);
  for (std::size_t n = 0; n < frags.size(); ++n) {
    const Fragment& fr = frags[n];
    const std::string where = " (frame " + std::to_string(n) + ")";
    if (fr.size < 64) throw IoError(file, "RLE fragment of " + std::to_string(fr.size) + " bytes has no 64-byte header" + where);
    if (le32(fr.data) != segments)
      throw IoError(file, "RLE header has " + std::to_string(le32(fr.data)) + " segments, expected " +
                              std::to_string(segments) + where);
    std::uint32_t previous = 63;
    for (std::uint32_t s = 0; s < segments; ++s) {
      const std::uint32_t at = le32(fr.data + 4 + 4 * s);
      if (at >= fr.size || at <= previous)
        throw IoError(file, "RLE segment " + std::to_string(s + 1) + " starts at byte " + std::to_string(at) +
                                (at >= fr.size ? ", past the end of its " + std::to_string(fr.size) + "-byte fragment"
                                               : ", inside the header or the previous segment") + where);
      previous = at;
    }
  }
}

bool starts_frame(const Fragment& fr, bool j2k) {
  if (j2k) return starts_codestream(std::vector<std::uint8_t>(fr.data, fr.data + std::min<std::size_t>(fr.size, 6)));
  return fr.size >= 2 && fr.data[0] == 0xFF && fr.data[1] == 0xD8;  // SOI
}

// JPEG, JPEG-LS and JPEG 2000 codestreams end with the marker FF D9 (EOI /
// EOC; ISO 10918-1 B.2.1, 14495-1, 15444-1 A.4.4), before at most a few
// padding bytes: a frame without it is truncated.
void check_jpeg_ends(const FileInfo& f, const std::vector<Fragment>& frags, const std::string& name, bool j2k) {
  std::vector<std::size_t> last;  // index of each frame's last fragment
  if (f.frames == 1) {
    last.push_back(frags.size() - 1);
  } else if (static_cast<std::int64_t>(frags.size()) == f.frames) {
    for (std::size_t i = 0; i < frags.size(); ++i) last.push_back(i);
  } else {
    for (std::size_t i = 1; i <= frags.size(); ++i)
      if (i == frags.size() || starts_frame(frags[i], j2k)) last.push_back(i - 1);
    if (static_cast<std::int64_t>(last.size()) != f.frames) return;  // the decoder splits them
  }
  for (std::size_t n = 0; n < last.size(); ++n) {
    const Fragment& fr = frags[last[n]];
    std::size_t end = fr.size;
    // Padding to an even length: 0x00, or 0xFF (pydicom's MR2_J2KR.dcm).
    while (end > 2 && fr.size - end < 8 && (fr.data[end - 1] == 0x00 || fr.data[end - 1] == 0xFF)) --end;
    if (end < 2 || fr.data[end - 2] != 0xFF || fr.data[end - 1] != 0xD9)
      throw IoError(f.path.string(), describe_tag(Tag::PixelData) + ": " + name + " frame " + std::to_string(n) +
                                         " does not end with the end-of-image marker FF D9 (truncated or corrupt)");
  }
}

// DCMTK 3.6.7's JPEG decoder (dcmjpeg, DJCodecDecoder::scanJpegDataForBitDepth)
// walks each fragment's markers to find the frame header's precision, and
// never moves past a TEM marker (FF 01): a fragment with one before its SOF
// made the load hang (fuzz_dicom). This takes the same walk (ISO 10918-1
// B.1.1.4: segments of a 2-byte length after the marker; SOI, EOI, RSTn and
// reserved markers without) and refuses the fragment when it would.
void check_jpeg_markers(const FileInfo& f, const std::vector<Fragment>& frags) {
  for (std::size_t n = 0; n < frags.size(); ++n) {
    const Uint8* d = frags[n].data;
    const std::size_t size = frags[n].size;
    auto length_at = [&](std::size_t o) { return (std::size_t(d[o + 2]) << 8 | d[o + 3]) + 2; };
    for (std::size_t o = 0; o + 4 < size;) {
      if (d[o] != 0xFF) break;  // not a marker: DCMTK stops looking
      const Uint8 m = d[o + 1];
      const bool sof = (m >= 0xC0 && m <= 0xCF) && m != 0xC4 && m != 0xC8 && m != 0xCC;
      if (sof) break;
      if (m == 0x01)
        throw IoError(f.path.string(), describe_tag(Tag::PixelData) + ": JPEG fragment " + std::to_string(n) +
                                           " has a TEM marker (FF 01) at byte " + std::to_string(o) +
                                           " before its frame header (corrupt; the JPEG decoder cannot pass it)");
      if (m == 0xC4 || m == 0xC8 || m == 0xCC || m >= 0xDA) o += m == 0xFF ? 1 : length_at(o);
      else if (m >= 0xD0 || (m > 0x02 && m <= 0xBF)) o += 2;  // RSTn, SOI, EOI; reserved
      else break;  // an invalid marker: DCMTK stops looking
    }
  }
}

// --- Native (or DCMTK-decompressed) pixel data ---------------------------

struct StoredBits {
  unsigned shift, bits;
  bool is_signed;
  std::int32_t operator()(std::uint32_t raw) const {
    raw = (raw >> shift) & ((std::uint32_t(1) << bits) - 1);
    if (is_signed && (raw >> (bits - 1)) & 1u) return static_cast<std::int32_t>(raw) - (std::int32_t(1) << bits);
    return static_cast<std::int32_t>(raw);
  }
};

void decode_native(const FileInfo& f, DcmDataset* ds, DcmElement* el, std::span<const std::int64_t> wanted,
                   const std::function<void(std::size_t, std::span<const std::int32_t>)>& sink) {
  // A decoder may rewrite the pixel module: read it again.
  const std::uint16_t bits_stored = get_us(ds, Tag::BitsStored).value_or(f.bits_stored);
  const std::uint16_t high_bit = get_us(ds, Tag::HighBit).value_or(f.high_bit);
  const std::uint16_t bits_allocated = get_us(ds, Tag::BitsAllocated).value_or(f.bits_allocated);
  if (bits_allocated != f.bits_allocated || bits_stored == 0 || bits_stored > bits_allocated ||
      high_bit + 1 < bits_stored || high_bit >= bits_allocated)
    throw IoError(f.path.string(), describe_tag(Tag::BitsStored) + " does not fit the decoded pixel data");
  const StoredBits stored{static_cast<unsigned>(high_bit + 1 - bits_stored), bits_stored, f.pixel_representation == 1};
  const std::size_t n = std::size_t(f.rows) * f.columns;
  const std::size_t need = n * static_cast<std::size_t>(f.frames) * (bits_allocated / 8);
  if (el->getLength() < need)
    throw IoError(f.path.string(), describe_tag(Tag::PixelData) + " holds " + std::to_string(el->getLength()) +
                                       " bytes, but Rows x Columns x NumberOfFrames needs " + std::to_string(need));
  const Uint8* bytes = nullptr;
  const Uint16* words = nullptr;
  OFCondition c = bits_allocated == 8 ? el->getUint8Array(const_cast<Uint8*&>(bytes))
                                      : el->getUint16Array(const_cast<Uint16*&>(words));
  if (!c.good() || (!bytes && !words))
    throw IoError(f.path.string(), describe_tag(Tag::PixelData) + " cannot be read: " + c.text());
  std::vector<std::int32_t> values(n);
  for (std::size_t w = 0; w < wanted.size(); ++w) {
    const std::size_t base = static_cast<std::size_t>(wanted[w]) * n;
    for (std::size_t p = 0; p < n; ++p) values[p] = stored(bytes ? bytes[base + p] : words[base + p]);
    sink(w, values);
  }
}

// Native pixel data at f.pixel_offset: each wanted frame read with pread
// from the open file and turned into stored values, no DCMTK parse.
void decode_native_direct(const FileInfo& f, const InputFile& input, std::span<const std::int64_t> wanted,
                          const std::function<void(std::size_t, std::span<const std::int32_t>)>& sink) {
  const StoredBits stored{static_cast<unsigned>(f.high_bit + 1 - f.bits_stored), f.bits_stored,
                          f.pixel_representation == 1};
  const std::size_t n = std::size_t(f.rows) * f.columns;
  const std::size_t frame_bytes = n * (f.bits_allocated / 8);
  const std::size_t need = frame_bytes * static_cast<std::size_t>(f.frames);
  if (f.pixel_length < need)
    throw IoError(f.path.string(), describe_tag(Tag::PixelData) + " holds " + std::to_string(f.pixel_length) +
                                       " bytes, but Rows x Columns x NumberOfFrames needs " + std::to_string(need));
  std::vector<unsigned char> raw(frame_bytes);
  std::vector<std::int32_t> values(n);
  for (std::size_t w = 0; w < wanted.size(); ++w) {
    detail::pread_exactly(input.fd(), f.pixel_offset + static_cast<std::uint64_t>(wanted[w]) * frame_bytes,
                          raw.data(), frame_bytes, f.path.string());
    if (f.bits_allocated == 8) {
      for (std::size_t p = 0; p < n; ++p) values[p] = stored(raw[p]);
    } else {
      for (std::size_t p = 0; p < n; ++p) values[p] = stored(std::uint32_t(raw[2 * p]) | std::uint32_t(raw[2 * p + 1]) << 8);
    }
    sink(w, values);
  }
}

// Decodes frames of the image as stored (a mosaic as one image).
void decode_stored(const FileInfo& f, std::span<const std::int64_t> frames,
                   const std::function<void(std::size_t, std::span<const std::int32_t>)>& sink) {
  // Opened again (inside the root): it must be the file whose header was
  // read, unchanged, so the slice's geometry and samples come from one file.
  const InputFile input = open_input(f.path, f.root);
  if (identity_of(input.stat()) != f.identity)
    throw IoError(f.path.string(), "changed since its header was read (replaced or rewritten during the load)");
  if (f.pixel_length > 0) return decode_native_direct(f, input, frames, sink);
  if (std::string bad = check_open_structure(input); !bad.empty())
    throw IoError(f.path.string(), "cannot be read as DICOM: " + bad);
  // DCMTK reads the pixel data later through the same name: `input` outlives ff.
  DcmFileFormat ff;
  const OFCondition c = ff.loadFile(OFFilename(input.name_for_libraries().c_str()), EXS_Unknown, EGL_noChange,
                                    DCM_MaxReadLength, ERM_autoDetect);
  if (!c.good()) throw IoError(f.path.string(), std::string("cannot be read as DICOM (truncated or corrupt): ") + c.text() + last_element(ff));
  DcmDataset* ds = ff.getDataset();
  DcmElement* el = nullptr;
  if (!ds->findAndGetElement(key(Tag::PixelData), el).good() || !el)
    throw IoError(f.path.string(), "missing " + describe_tag(Tag::PixelData));
  const DcmXfer xfer(ds->getOriginalXfer());
  if (!xfer.isEncapsulated()) return decode_native(f, ds, el, frames, sink);
  std::string name;
  const std::string uid = xfer.getXferID();
  if (!can_decode(uid, &name))
    throw IoError(f.path.string(), "transfer syntax " + uid + " (" + name + ") cannot be decoded");
  if (uid == "1.2.840.10008.1.2.5") check_rle(f, fragments_of(f, ds, el));
  else {
    const std::vector<Fragment> frags = fragments_of(f, ds, el);
    check_jpeg_ends(f, frags, name, is_j2k_syntax(uid));
    if (uid == "1.2.840.10008.1.2.4.50" || uid == "1.2.840.10008.1.2.4.51" || uid == "1.2.840.10008.1.2.4.57" ||
        uid == "1.2.840.10008.1.2.4.70")
      check_jpeg_markers(f, frags);  // DCMTK's dcmjpeg decodes these
  }
  if (is_j2k_syntax(uid)) return decode_j2k(f, ds, el, frames, sink);
  // JPEG, JPEG-LS and RLE: DCMTK's registered codecs decompress in place.
  const OFCondition d = ds->chooseRepresentation(EXS_LittleEndianExplicit, nullptr);
  if (!d.good() || !ds->canWriteXfer(EXS_LittleEndianExplicit))
    throw IoError(f.path.string(), describe_tag(Tag::PixelData) + ": decoding " + name + " failed: " + d.text());
  if (!ds->findAndGetElement(key(Tag::PixelData), el).good() || !el)
    throw IoError(f.path.string(), "missing " + describe_tag(Tag::PixelData) + " after decoding");
  decode_native(f, ds, el, frames, sink);
}

// Cuts tile t out of a decoded mosaic (tiles row by row).
void cut_tile(const FileInfo& f, std::span<const std::int32_t> mosaic, std::int64_t t, std::vector<std::int32_t>& tile) {
  const std::size_t r0 = static_cast<std::size_t>(t / f.tiles_per_row) * f.rows;
  const std::size_t c0 = static_cast<std::size_t>(t % f.tiles_per_row) * f.columns;
  tile.resize(std::size_t(f.rows) * f.columns);
  for (std::size_t r = 0; r < f.rows; ++r)
    std::copy_n(mosaic.begin() + static_cast<std::ptrdiff_t>((r0 + r) * f.stored_columns + c0), f.columns,
                tile.begin() + static_cast<std::ptrdiff_t>(r * f.columns));
}

}  // namespace

void decode_frames(const FileInfo& f, std::span<const std::int64_t> frames,
                   const std::function<void(std::size_t, std::span<const std::int32_t>)>& sink) {
  initialise_dcmtk();
  for (std::int64_t k : frames)
    if (k < 0 || k >= f.frames) throw IoError(f.path.string(), "frame " + std::to_string(k) + " does not exist");
  if (f.tiles_per_row == 0) return decode_stored(f, frames, sink);
  // A mosaic: decode the stored image once, then hand out its tiles.
  FileInfo whole = f;
  whole.rows = f.stored_rows;
  whole.columns = f.stored_columns;
  whole.frames = 1;
  std::vector<std::int32_t> mosaic, tile;
  const std::int64_t first = 0;
  decode_stored(whole, {&first, 1}, [&](std::size_t, std::span<const std::int32_t> v) { mosaic.assign(v.begin(), v.end()); });
  for (std::size_t n = 0; n < frames.size(); ++n) {
    cut_tile(f, mosaic, frames[n], tile);
    sink(n, tile);
  }
}

}  // namespace isocast::dicom
