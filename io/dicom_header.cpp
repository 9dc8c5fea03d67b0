// One DICOM file's header with DCMTK (io/dicom_file.h): the scan pass.
#include "io/dicom_file.h"

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdict.h>
#include <dcmtk/dcmdata/dcdatset.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcmetinf.h>
#include <dcmtk/dcmdata/dcrledrg.h>
#include <dcmtk/dcmdata/dcuid.h>
#include <dcmtk/dcmdata/dcxfer.h>
#include <dcmtk/dcmjpeg/djdecode.h>
#include <dcmtk/dcmjpls/djdecode.h>
#include <dcmtk/oflog/oflog.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>
#include <fstream>
#include <mutex>

#include "io/dicom_file_parts.h"
#include "io/dicom_tags.h"
#include "io/dicom_text.h"
#include "io/error.h"
#include "io/file_access.h"

namespace isocast::dicom {
namespace parts {

DcmTagKey key(Tag t) { return DcmTagKey(spec(t).group, spec(t).element); }

bool has_dicm_magic(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  char buf[132] = {};
  if (!in.read(buf, sizeof buf)) return false;
  return std::memcmp(buf + 128, "DICM", 4) == 0;
}

std::optional<std::uint16_t> get_us(DcmItem* item, Tag t) {
  Uint16 v = 0;
  if (item && item->findAndGetUint16(key(t), v).good()) return v;
  return std::nullopt;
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

}  // namespace parts

using namespace parts;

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

// The most a transfer syntax's codec can expand its bytes, where the format
// bounds it: RLE (PS3.5 G.3.1) is PackBits, at most 128 bytes from 2
// (64:1); lossless JPEG (ITU T.81 process 14) codes every sample with a
// Huffman code of at least one bit (8 samples, 16 bytes of 16-bit samples,
// per byte). DCT JPEG, JPEG-LS (run mode) and JPEG 2000 have no useful
// bound: kMaxCompressionRatio.
std::uintmax_t max_compression_ratio(const std::string& xfer) {
  if (xfer == "1.2.840.10008.1.2.5") return 64;
  if (xfer == "1.2.840.10008.1.2.4.57" || xfer == "1.2.840.10008.1.2.4.70") return 16;
  return kMaxCompressionRatio;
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
  const DcmXfer xfer(ds->getOriginalXfer());
  if (xfer.isEncapsulated()) {
    // Compressed: the exact length is known only after decoding, so bound
    // the decoded size by the file's before any decoder allocates it.
    const std::uintmax_t ratio = max_compression_ratio(xfer.getXferID());
    if (need > ratio * file_size + kAlwaysAllowedBytes)
      f.problem = "Rows x Columns x NumberOfFrames (" + std::to_string(f.rows) + " x " + std::to_string(f.columns) +
                  " x " + std::to_string(f.frames) + ") would decode to " + std::to_string(need) +
                  " bytes from a file of " + std::to_string(file_size) + " (more than " + std::to_string(ratio) +
                  ":1, " + xfer.getXferName() + "): refused as implausible";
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

}  // namespace

void initialise_dcmtk() {
  static std::once_flag once;
  std::call_once(once, [] {
    OFLog::configure(OFLogger::FATAL_LOG_LEVEL);
    // The file meta group is the run of (0002,xxxx) elements, as the
    // structure pre-scan reads it: by default DCMTK trusts (0002,0000)'s
    // group length instead and reads elements of other groups inside it as
    // meta elements, so the two parsers started the dataset (and a deflated
    // stream) at different bytes and DCMTK allocated a value length the
    // pre-scan never saw (fuzz_dicom: 1.2 GB from a 4 kB file).
    dcmIgnoreFileMetaInformationGroupLength.set(OFTrue);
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

}  // namespace isocast::dicom
