// Reading one DICOM file with DCMTK: the header pass and frame decoding.
#include "io/dicom_file.h"

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdict.h>
#include <dcmtk/dcmdata/dcdatset.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcmetinf.h>
#include <dcmtk/dcmdata/dcpixel.h>
#include <dcmtk/dcmdata/dcpixseq.h>
#include <dcmtk/dcmdata/dcpxitem.h>
#include <dcmtk/dcmdata/dcrledrg.h>
#include <dcmtk/dcmdata/dcuid.h>
#include <dcmtk/dcmdata/dcxfer.h>
#include <dcmtk/dcmjpeg/djdecode.h>
#include <dcmtk/dcmjpls/djdecode.h>
#include <dcmtk/oflog/oflog.h>
#include <openjpeg.h>
#include <zlib.h>

#include <algorithm>
#include <cctype>
#include <cstring>
#include <fstream>
#include <mutex>

#include "io/dicom_tags.h"
#include "io/dicom_text.h"
#include "io/error.h"
#include "io/file_access.h"
#include "io/load_samples.h"

namespace isocast::dicom {
namespace {

// Elements longer than this stay on disk in the scan pass (pixel data).
constexpr Uint32 kMaxReadLength = 4096;
// The dictionary's place on Debian (package libdcmtk17), used only when
// DCMTK did not find one through its own default or DCMDICTPATH.
constexpr const char* kDebianDictionary = "/usr/share/libdcmtk17/dicom.dic";

// Compressed pixel data may decode to at most this many times the file's
// size (plus a little): hostile Rows/Columns/NumberOfFrames are refused
// before a decoder allocates for them.
constexpr std::uintmax_t kMaxCompressionRatio = 4096;
constexpr std::uintmax_t kAlwaysAllowedBytes = 1u << 20;

DcmTagKey key(Tag t) { return DcmTagKey(spec(t).group, spec(t).element); }

bool has_dicm_magic(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  char buf[132] = {};
  if (!in.read(buf, sizeof buf)) return false;
  return std::memcmp(buf + 128, "DICM", 4) == 0;
}

std::string get_string(DcmItem* item, Tag t) {
  OFString s;
  if (item && item->findAndGetOFStringArray(key(t), s).good()) {
    std::string r = s.c_str();
    while (!r.empty() && (r.back() == ' ' || r.back() == '\0')) r.pop_back();
    return r;
  }
  return {};
}

// Reads `n` numbers of a DS/IS/US/FD element. Absent: nullopt. Present but
// with the wrong count or unparsable: nullopt and `problem` names the tag.
template <std::size_t N>
std::optional<std::array<double, N>> get_numbers(DcmItem* item, Tag t, std::string& problem) {
  DcmElement* el = nullptr;
  if (!item || !item->findAndGetElement(key(t), el).good() || !el) return std::nullopt;
  if (el->getVM() == 0) return std::nullopt;
  std::array<double, N> v{};
  if (el->getVM() < N) {
    if (problem.empty()) problem = describe_tag(t) + " has " + std::to_string(el->getVM()) +
                                   " values, expected " + std::to_string(N);
    return std::nullopt;
  }
  for (std::size_t k = 0; k < N; ++k) {
    Float64 d = 0;
    OFCondition c = item->findAndGetFloat64(key(t), d, static_cast<unsigned long>(k));
    if (!c.good()) {
      // Integer VRs (US, UL, IS) answer through getSint32 / getUint16.
      Sint32 s = 0;
      Uint16 u = 0;
      if (el->getSint32(s, static_cast<unsigned long>(k)).good()) d = s;
      else if (el->getUint16(u, static_cast<unsigned long>(k)).good()) d = u;
      else {
        if (problem.empty()) problem = describe_tag(t) + " is not a number";
        return std::nullopt;
      }
    }
    if (!std::isfinite(d)) {
      if (problem.empty()) problem = describe_tag(t) + " is not finite";
      return std::nullopt;
    }
    v[k] = d;
  }
  return v;
}

std::optional<double> get_number(DcmItem* item, Tag t, std::string& problem) {
  auto v = get_numbers<1>(item, t, problem);
  return v ? std::optional<double>((*v)[0]) : std::nullopt;
}

std::optional<std::uint16_t> get_us(DcmItem* item, Tag t) {
  Uint16 v = 0;
  if (item && item->findAndGetUint16(key(t), v).good()) return v;
  return std::nullopt;
}

DcmItem* first_item(DcmItem* item, Tag sequence) {
  DcmItem* r = nullptr;
  if (item && item->findAndGetSequenceItem(key(sequence), r, 0).good()) return r;
  return nullptr;
}

// The first n values of a multi-valued string ("A\\B\\C\\D", 3 -> "A\\B\\C").
std::string first_values(const std::string& multi, int n) {
  std::size_t pos = 0;
  for (int i = 0; i < n; ++i) {
    pos = multi.find('\\', pos);
    if (pos == std::string::npos) return multi;
    if (i < n - 1) ++pos;
  }
  return multi.substr(0, pos);
}

// Fields of the Image Plane and rescale modules found directly in `item`
// (the dataset itself, or a functional-group macro item).
void read_plane(DcmItem* item, FrameInfo& f, std::string& problem) {
  if (!item) return;
  if (auto v = get_numbers<3>(item, Tag::ImagePositionPatient, problem)) f.position = Vec3{(*v)[0], (*v)[1], (*v)[2]};
  if (auto v = get_numbers<6>(item, Tag::ImageOrientationPatient, problem)) f.orientation = *v;
  if (auto v = get_numbers<2>(item, Tag::PixelSpacing, problem)) f.pixel_spacing = *v;
  if (auto v = get_number(item, Tag::SliceThickness, problem)) f.slice_thickness = *v;
  if (auto v = get_number(item, Tag::SpacingBetweenSlices, problem)) f.spacing_between_slices = *v;
  if (auto v = get_number(item, Tag::RescaleSlope, problem)) f.slope = *v;
  if (auto v = get_number(item, Tag::RescaleIntercept, problem)) f.intercept = *v;
  std::string ignored;  // a malformed window is not worth refusing a volume
  auto c = get_numbers<1>(item, Tag::WindowCenter, ignored);
  auto w = get_numbers<1>(item, Tag::WindowWidth, ignored);
  if (c && w && (*w)[0] > 0) f.window = Window{(*c)[0], (*w)[0]};
}

// Applies one functional-groups item (shared or per-frame) to a frame.
void read_functional_groups(DcmItem* groups, FrameInfo& f, std::string& problem) {
  if (!groups) return;
  read_plane(first_item(groups, Tag::PlanePositionSequence), f, problem);
  read_plane(first_item(groups, Tag::PlaneOrientationSequence), f, problem);
  read_plane(first_item(groups, Tag::PixelMeasuresSequence), f, problem);
  read_plane(first_item(groups, Tag::PixelValueTransformationSequence), f, problem);
  read_plane(first_item(groups, Tag::FrameVOILUTSequence), f, problem);
  for (Tag t : {Tag::MRImageFrameTypeSequence, Tag::CTImageFrameTypeSequence})
    if (DcmItem* ft = first_item(groups, t)) f.frame_type = get_string(ft, Tag::FrameType);
  if (DcmItem* fc = first_item(groups, Tag::FrameContentSequence)) {
    std::string ignored;
    if (auto v = get_number(fc, Tag::TemporalPositionIndex, ignored)) f.temporal_index = static_cast<std::int64_t>(*v);
  }
}

// ", stopped in or after PixelData (7FE0,0010)": where a broken file ends.
std::string last_element(DcmFileFormat& ff) {
  DcmDataset* ds = ff.getDataset();
  if (!ds || ds->card() == 0) return {};
  DcmElement* el = ds->getElement(ds->card() - 1);
  if (!el) return {};
  char buf[16];
  std::snprintf(buf, sizeof buf, " (%04X,%04X)", el->getGTag(), el->getETag());
  return std::string(", stopped in or after ") + DcmTag(el->getTag()).getTagName() + buf;
}

void read_identity(DcmFileFormat& ff, FileInfo& f) {
  DcmDataset* ds = ff.getDataset();
  f.sop_class_uid = get_string(ds, Tag::SOPClassUID);
  f.sop_instance_uid = get_string(ds, Tag::SOPInstanceUID);
  f.series_uid = get_string(ds, Tag::SeriesInstanceUID);
  f.study_uid = get_string(ds, Tag::StudyInstanceUID);
  f.modality = get_string(ds, Tag::Modality);
  std::string note;
  f.description = text_to_utf8(get_string(ds, Tag::SeriesDescription), get_string(ds, Tag::SpecificCharacterSet), &note);
  if (!note.empty()) f.notes.push_back(describe_tag(Tag::SeriesDescription) + ": " + note);
  f.image_type = get_string(ds, Tag::ImageType);
  f.photometric = get_string(ds, Tag::PhotometricInterpretation);
  f.transfer_syntax = get_string(ff.getMetaInfo(), Tag::TransferSyntaxUID);
  if (f.transfer_syntax.empty()) f.transfer_syntax = DcmXfer(ds->getOriginalXfer()).getXferID();
  std::string ignored;
  if (auto v = get_number(ds, Tag::SeriesNumber, ignored)) {
    f.series_number = static_cast<long>(*v);
    f.has_series_number = true;
  }
  if (auto v = get_number(ds, Tag::InstanceNumber, ignored)) {
    f.instance_number = static_cast<long>(*v);
    f.has_instance_number = true;
  }
  f.mosaic = f.image_type.find("MOSAIC") != std::string::npos;
}

// Image Pixel module fields; sets f.problem for missing or impossible ones.
void read_pixel_module(DcmDataset* ds, FileInfo& f) {
  auto need = [&](Tag t) -> std::uint16_t {
    auto v = get_us(ds, t);
    if (!v && f.problem.empty()) f.problem = "missing " + describe_tag(t);
    return v.value_or(0);
  };
  f.rows = need(Tag::Rows);
  f.columns = need(Tag::Columns);
  f.bits_allocated = need(Tag::BitsAllocated);
  f.bits_stored = get_us(ds, Tag::BitsStored).value_or(f.bits_allocated);
  f.high_bit = get_us(ds, Tag::HighBit).value_or(static_cast<std::uint16_t>(f.bits_stored - 1));
  f.pixel_representation = get_us(ds, Tag::PixelRepresentation).value_or(0);
  f.samples_per_pixel = get_us(ds, Tag::SamplesPerPixel).value_or(1);
  if (!f.problem.empty()) return;
  if (f.rows == 0 || f.columns == 0)
    f.problem = describe_tag(f.rows == 0 ? Tag::Rows : Tag::Columns) + " is 0";
  else if (f.bits_allocated != 8 && f.bits_allocated != 16)
    f.problem = describe_tag(Tag::BitsAllocated) + " is " + std::to_string(f.bits_allocated) +
                " (only 8 and 16 are supported)";
  else if (f.bits_stored == 0 || f.bits_stored > f.bits_allocated || f.high_bit >= f.bits_allocated ||
           f.high_bit + 1 < f.bits_stored)
    f.problem = describe_tag(Tag::BitsStored) + " / " + describe_tag(Tag::HighBit) + " (" +
                std::to_string(f.bits_stored) + " / " + std::to_string(f.high_bit) +
                ") do not fit BitsAllocated " + std::to_string(f.bits_allocated);
  else if (f.samples_per_pixel != 1)
    f.problem = describe_tag(Tag::SamplesPerPixel) + " is " + std::to_string(f.samples_per_pixel) +
                ": colour images are not supported";
}

// NumberOfFrames, checked against the file size before anything is sized by it.
void read_frame_count(DcmDataset* ds, FileInfo& f, std::uintmax_t file_size) {
  std::string problem;
  auto n = get_number(ds, Tag::NumberOfFrames, problem);
  if (!problem.empty()) {
    f.problem = problem;
    return;
  }
  const double frames = n.value_or(1.0);
  if (frames < 1 || frames != std::floor(frames) || frames > static_cast<double>(file_size))
    f.problem = describe_tag(Tag::NumberOfFrames) + " is " + std::to_string(frames) +
                ", impossible for a file of " + std::to_string(file_size) + " bytes";
  else
    f.frames = static_cast<std::int64_t>(frames);
}

// Native pixel data must hold Rows x Columns x frames samples, and the file
// must be long enough to hold them.
void check_pixel_length(DcmDataset* ds, FileInfo& f, std::uintmax_t file_size) {
  DcmElement* el = nullptr;
  if (!ds->findAndGetElement(key(Tag::PixelData), el).good() || !el) {
    f.problem = "missing " + describe_tag(Tag::PixelData);
    return;
  }
  const std::uintmax_t need = std::uintmax_t(f.rows) * f.columns * (f.bits_allocated / 8) *
                              static_cast<std::uintmax_t>(f.frames);
  if (DcmXfer(ds->getOriginalXfer()).isEncapsulated()) {
    // Compressed: the exact length is known only after decoding, so bound
    // the decoded size by the file's before any decoder allocates it.
    if (need > kMaxCompressionRatio * file_size + kAlwaysAllowedBytes)
      f.problem = "Rows x Columns x NumberOfFrames (" + std::to_string(f.rows) + " x " + std::to_string(f.columns) +
                  " x " + std::to_string(f.frames) + ") would decode to " + std::to_string(need) +
                  " bytes from a file of " + std::to_string(file_size) + " (more than " +
                  std::to_string(kMaxCompressionRatio) + ":1): refused as implausible";
    return;
  }
  const std::uintmax_t have = el->getLengthField();
  if (have < need || need > file_size)
    f.problem = describe_tag(Tag::PixelData) + " holds " + std::to_string(std::min(have, file_size)) +
                " bytes, but Rows x Columns x NumberOfFrames x BitsAllocated/8 needs " + std::to_string(need);
}

// Per-frame geometry: top-level fields, then the shared functional groups,
// then the frame's own (each later one overriding).
void read_frames(DcmDataset* ds, FileInfo& f) {
  FrameInfo base;
  // Classic files split on ImageType values 1-3 (ORIGINAL\PRIMARY\AXIAL vs
  // LOCALIZER); later values are vendor detail (GE's "ADD"). Enhanced
  // files split on the whole FrameType (magnitude vs field map).
  base.frame_type = first_values(f.image_type, 3);
  std::string problem;
  read_plane(ds, base, problem);
  DcmItem* shared = first_item(ds, Tag::SharedFunctionalGroupsSequence);
  DcmSequenceOfItems* per_frame = nullptr;
  ds->findAndGetSequence(key(Tag::PerFrameFunctionalGroupsSequence), per_frame);
  f.enhanced = shared || per_frame;
  read_functional_groups(shared, base, problem);
  if (per_frame && per_frame->card() != static_cast<unsigned long>(f.frames) && problem.empty())
    problem = describe_tag(Tag::PerFrameFunctionalGroupsSequence) + " has " +
              std::to_string(per_frame->card()) + " items for " + std::to_string(f.frames) + " frames";
  f.frame.assign(static_cast<std::size_t>(f.frames), base);
  for (std::int64_t i = 0; per_frame && i < f.frames && i < static_cast<std::int64_t>(per_frame->card()); ++i)
    read_functional_groups(per_frame->getItem(static_cast<unsigned long>(i)), f.frame[i], problem);
  if (f.problem.empty()) f.problem = problem;
}

// --- Siemens mosaic -------------------------------------------------------

// One entry of a Siemens CSA2 ("SV10") header: its name and item strings.
// Layout: "SV10" + 4 bytes, tag count (u32) + 4 bytes; per tag a 64-byte
// name, vm, vr[4], syngodt, item count, 4 bytes; per item four i32 (the
// second is the length) and the value padded to 4 bytes.
std::optional<std::vector<std::string>> csa_items(const std::uint8_t* data, std::size_t size, std::string_view wanted) {
  auto u32 = [&](std::size_t at) {
    std::uint32_t v = 0;
    std::memcpy(&v, data + at, 4);
    return v;
  };
  if (size < 16 || std::memcmp(data, "SV10", 4) != 0) return std::nullopt;
  const std::uint32_t tags = u32(8);
  std::size_t pos = 16;
  for (std::uint32_t t = 0; t < tags && t < 1000; ++t) {
    if (pos + 84 > size) return std::nullopt;
    const std::string name(reinterpret_cast<const char*>(data + pos), strnlen(reinterpret_cast<const char*>(data + pos), 64));
    const std::uint32_t items = u32(pos + 76);
    pos += 84;
    std::vector<std::string> values;
    for (std::uint32_t i = 0; i < items && i < 1000; ++i) {
      if (pos + 16 > size) return std::nullopt;
      const std::uint32_t len = u32(pos + 4);
      pos += 16;
      if (len > size - pos) return std::nullopt;
      values.emplace_back(reinterpret_cast<const char*>(data + pos), strnlen(reinterpret_cast<const char*>(data + pos), len));
      pos += (len + 3u) & ~3u;
    }
    if (name == wanted) return values;
  }
  return std::nullopt;
}

// Re-describes a mosaic file as a multi-frame file of its tiles, each with
// its own position: IPP names the corner of the whole mosaic, so the first
// tile sits (stored - tile) / 2 pixels further along rows and columns, and
// tiles follow along the slice normal at SpacingBetweenSlices (nibabel's
// MosaicWrapper; dcm2niix does the same).
void untile_mosaic(DcmDataset* ds, FileInfo& f) {
  auto keep_2d = [&](const std::string& why) {
    f.notes.push_back("Siemens mosaic not un-tiled (" + why + "): loaded as one 2D image of tiles");
  };
  const Uint8* csa = nullptr;
  DcmElement* el = nullptr;
  if (!ds->findAndGetElement(key(Tag::CsaImageHeaderInfo), el).good() || !el ||
      !el->getUint8Array(const_cast<Uint8*&>(csa)).good() || !csa)
    return keep_2d("no " + describe_tag(Tag::CsaImageHeaderInfo));
  const std::size_t size = el->getLength();
  const auto count = csa_items(csa, size, "NumberOfImagesInMosaic");
  const long n = count && !count->empty() ? std::strtol((*count)[0].c_str(), nullptr, 10) : 0;
  const int per_row = static_cast<int>(std::ceil(std::sqrt(static_cast<double>(n))));
  if (n < 1 || f.frames != 1 || f.frame.size() != 1 || per_row < 1 || f.rows % per_row || f.columns % per_row)
    return keep_2d("NumberOfImagesInMosaic missing or not fitting Rows x Columns");
  FrameInfo base = f.frame[0];
  if (!base.position || !base.orientation || !base.pixel_spacing) return keep_2d("no image plane");
  const Vec3 x{(*base.orientation)[0], (*base.orientation)[1], (*base.orientation)[2]};
  const Vec3 y{(*base.orientation)[3], (*base.orientation)[4], (*base.orientation)[5]};
  Vec3 normal = cross(x, y);
  if (auto v = csa_items(csa, size, "SliceNormalVector"); v && v->size() == 3) {
    const Vec3 csa_normal{std::atof((*v)[0].c_str()), std::atof((*v)[1].c_str()), std::atof((*v)[2].c_str())};
    if (dot(csa_normal, normal) < 0) normal = -normal;
  }
  const double step = base.spacing_between_slices.value_or(base.slice_thickness.value_or(1.0));
  f.stored_rows = f.rows;
  f.stored_columns = f.columns;
  f.tiles_per_row = per_row;
  f.rows = static_cast<std::uint16_t>(f.rows / per_row);
  f.columns = static_cast<std::uint16_t>(f.columns / per_row);
  const auto& ps = *base.pixel_spacing;
  const Vec3 first = *base.position + x * (ps[1] * (f.stored_columns - f.columns) / 2.0) +
                     y * (ps[0] * (f.stored_rows - f.rows) / 2.0);
  f.frames = n;
  f.frame.assign(static_cast<std::size_t>(n), base);
  for (long s = 0; s < n; ++s) f.frame[static_cast<std::size_t>(s)].position = first + normal * (step * static_cast<double>(s));
  f.notes.push_back("Siemens mosaic: " + std::to_string(n) + " tiles of " + std::to_string(f.columns) + " x " +
                    std::to_string(f.rows) + " un-tiled (NumberOfImagesInMosaic from the CSA header)");
}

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

// A raw deflate stream (PS3.5 A.5) after `offset` bytes of a file.
class InflateSource : public ByteSource {
 public:
  InflateSource(const std::filesystem::path& p, std::uint64_t offset) : in_(p, std::ios::binary) {
    in_.seekg(static_cast<std::streamoff>(offset));
    ok_ = in_ && inflateInit2(&z_, -MAX_WBITS) == Z_OK;
  }
  ~InflateSource() override {
    if (ok_) inflateEnd(&z_);
  }
  bool read(std::uint8_t* out, std::size_t n) override {
    if (!ok_) return false;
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
  bool ok_ = false;
  bool ended_ = false;  // Z_STREAM_END seen
};

enum class Syntax { ImplicitLittle, ExplicitLittle, ExplicitBig };

struct ElementHeader {
  std::uint16_t group = 0, element = 0;
  char vr[2] = {0, 0};  // explicit VR only
  std::uint32_t length = 0;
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

struct StructureError {
  std::string what;
};

// Where the top-level PixelData value lies (defined length only).
struct PixelLocation {
  int found = 0;  // how many top-level PixelData elements with a defined length
  std::uint64_t offset = 0, length = 0;
};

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

void initialise_dcmtk() {
  static std::once_flag once;
  std::call_once(once, [] {
    OFLog::configure(OFLogger::FATAL_LOG_LEVEL);
    if (!dcmDataDict.isDictionaryLoaded() && std::filesystem::exists(kDebianDictionary)) {
      DcmDataDictionary& dict = dcmDataDict.wrlock();
      dict.loadDictionary(kDebianDictionary);
      dcmDataDict.wrunlock();
    }
    DJDecoderRegistration::registerCodecs();
    DJLSDecoderRegistration::registerCodecs();
    DcmRLEDecoderRegistration::registerCodecs();
  });
}

bool can_decode(const std::string& xfer, std::string* name) {
  DcmXfer x(xfer.c_str());
  if (name) *name = x.getXfer() == EXS_Unknown ? "unknown transfer syntax" : x.getXferName();
  if (x.getXfer() == EXS_Unknown) return false;
  if (!x.isEncapsulated()) return true;
  static constexpr const char* kDecodable[] = {
      "1.2.840.10008.1.2.4.50", "1.2.840.10008.1.2.4.51", "1.2.840.10008.1.2.4.57",
      "1.2.840.10008.1.2.4.70", "1.2.840.10008.1.2.4.80", "1.2.840.10008.1.2.4.81",
      "1.2.840.10008.1.2.5",    "1.2.840.10008.1.2.4.90", "1.2.840.10008.1.2.4.91"};
  return std::find(std::begin(kDecodable), std::end(kDecodable), xfer) != std::end(kDecodable);
}

namespace {

// What the pre-scan learnt of the pixel data, for read_header.
struct PixelScan {
  PixelLocation where;
  Syntax syntax = Syntax::ExplicitLittle;
  bool deflated = false;
};

// check_structure of an open file (read through its /proc/self/fd name).
std::string check_open_structure(const InputFile& input, PixelScan* scan = nullptr) {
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
      InflateSource inflated(path, file.pos);
      StructureWalker(inflated, syntax).elements(std::nullopt, 0, true);
    } else {
      StructureWalker(file, syntax, scan ? &scan->where : nullptr).elements(std::nullopt, 0, true);
    }
  } catch (const StructureError& e) {
    return e.what;
  }
  return {};
}

}  // namespace

std::string check_structure(const std::filesystem::path& path) {
  try {
    return check_open_structure(open_input(path, nullptr));
  } catch (const IoError& e) {
    return std::string("cannot be read: ") + e.what();
  }
}

std::optional<FileInfo> read_header(const std::filesystem::path& path, const InputRoot* root) {
  initialise_dcmtk();
  // One open for every read of the pass; gone meanwhile: not an image.
  const std::optional<InputFile> input = open_input_if_exists(path, root);
  if (!input) return std::nullopt;
  const std::string name = input->name_for_libraries();
  const std::uintmax_t file_size = input->size();
  const bool part10 = has_dicm_magic(name);
  // Step 1: the structure pre-scan, before DCMTK parses (and recurses).
  PixelScan pixels;
  if (std::string bad = check_open_structure(*input, &pixels); !bad.empty()) {
    if (!part10) return std::nullopt;  // not DICOM (or not recognisably so)
    FileInfo f;
    f.path = path;
    f.problem = "cannot be read as DICOM: " + bad;
    return f;
  }
  // DCMTK reads long elements later through the same name: `input` outlives ff.
  DcmFileFormat ff;
  const OFCondition c = ff.loadFile(OFFilename(name.c_str()), EXS_Unknown, EGL_noChange, kMaxReadLength, ERM_autoDetect);
  FileInfo f;
  f.path = path;
  f.root = root;
  f.identity = identity_of(input->stat());
  read_identity(ff, f);
  if (!c.good()) {
    if (!part10) return std::nullopt;  // not DICOM at all
    f.problem = std::string("cannot be read as DICOM (truncated or corrupt): ") + c.text() + last_element(ff);
    return f;
  }
  if (!part10 && f.sop_class_uid.empty()) return std::nullopt;
  const std::string media = get_string(ff.getMetaInfo(), Tag::MediaStorageSOPClassUID);
  if (media == UID_MediaStorageDirectoryStorage || f.sop_class_uid == UID_MediaStorageDirectoryStorage)
    return std::nullopt;
  DcmDataset* ds = ff.getDataset();
  if (!ds->tagExists(key(Tag::PixelData)) && !ds->tagExists(key(Tag::Rows))) return std::nullopt;  // not an image
  read_pixel_module(ds, f);
  if (f.problem.empty()) read_frame_count(ds, f, file_size);
  if (f.problem.empty()) check_pixel_length(ds, f, file_size);
  if (f.problem.empty()) read_frames(ds, f);
  if (f.problem.empty() && f.mosaic) untile_mosaic(ds, f);
  if (auto t = get_number(ds, Tag::GantryDetectorTilt, f.problem)) f.gantry_tilt = *t;
  // Native little-endian pixel data, located by the pre-scan in the same
  // encoding DCMTK read: decode_frames reads it directly.
  const E_TransferSyntax xs = ds->getOriginalXfer();
  const bool same_syntax = (xs == EXS_LittleEndianImplicit && pixels.syntax == Syntax::ImplicitLittle) ||
                           (xs == EXS_LittleEndianExplicit && pixels.syntax == Syntax::ExplicitLittle);
  if (f.problem.empty() && same_syntax && !pixels.deflated && pixels.where.found == 1 &&
      pixels.where.offset + pixels.where.length <= file_size) {
    f.pixel_offset = pixels.where.offset;
    f.pixel_length = pixels.where.length;
  }
  return f;
}

namespace {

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
  else check_jpeg_ends(f, fragments_of(f, ds, el), name, is_j2k_syntax(uid));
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
