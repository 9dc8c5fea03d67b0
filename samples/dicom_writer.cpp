// The CT Image Storage series writer (DCMTK). What it writes and why is in
// dicom_writer.h.
#include "samples/dicom_writer.h"

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcdict.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcuid.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <numeric>
#include <variant>

#include "io/error.h"

namespace isocast {

std::string format_decimal_string(double v) {
  if (!std::isfinite(v)) throw std::invalid_argument("decimal string of a non-finite value");
  if (v == 0) return "0";
  char buf[64];
  // The shortest round-trip form (fixed or scientific, whichever is shorter).
  const auto [end, ec] = std::to_chars(buf, buf + sizeof buf, v);
  if (ec == std::errc() && end - buf <= 16) return std::string(buf, end);
  std::string best;
  // Shortest %g that reads back exactly, as long as it fits in 16 characters.
  for (int precision = 1; precision <= 17; ++precision) {
    std::snprintf(buf, sizeof buf, "%.*g", precision, v);
    if (std::strlen(buf) > 16) break;
    best = buf;
    if (std::strtod(buf, nullptr) == v) return best;
  }
  if (best.empty()) throw std::invalid_argument("value does not fit a DICOM decimal string");
  return best;
}

namespace {

// The geometry of one series, from the affine (CONVENTIONS.md).
struct SeriesGeometry {
  Vec3 x, y, normal;        // IOP rows and columns, N = X x Y
  double row_spacing = 0;   // PixelSpacing[0] = |column 1|
  double col_spacing = 0;   // PixelSpacing[1] = |column 0|
  double slice_step = 0;    // |column 2 . N|
  double tilt_deg = 0;      // angle between column 2 and N
};

SeriesGeometry series_geometry(const Mat4& m, const std::string& dir) {
  SeriesGeometry g;
  g.col_spacing = length(m.column(0));
  g.row_spacing = length(m.column(1));
  g.x = normalize(m.column(0));
  g.y = normalize(m.column(1));
  if (std::abs(dot(g.x, g.y)) > 1e-9)
    throw IoError(dir, "the affine's first two columns are not orthogonal; DICOM image planes "
                       "cannot represent it");
  g.normal = cross(g.x, g.y);
  const Vec3 c2 = m.column(2);
  const double along = dot(c2, g.normal);
  g.slice_step = std::abs(along);
  if (!(g.slice_step > 0)) throw IoError(dir, "the affine's slice step lies in the image plane");
  // Gantry tilt: the angle between the slice step and the plane's normal,
  // signed by the lean of the step towards +Y.
  const Vec3 n_along = along > 0 ? g.normal : -g.normal;
  const double cosine = std::clamp(dot(normalize(c2), n_along), -1.0, 1.0);
  g.tilt_deg = std::acos(cosine) * 180.0 / M_PI;
  if (dot(c2, g.y) < 0) g.tilt_deg = -g.tilt_deg;
  return g;
}

std::string ds_list(std::initializer_list<double> values) {
  std::string s;
  for (double v : values) {
    if (!s.empty()) s += '\\';
    s += format_decimal_string(v);
  }
  return s;
}

std::string new_uid(const char* root) {
  char uid[100];
  dcmGenerateUniqueIdentifier(uid, root);
  return uid;
}

// How samples become stored int16 values.
struct Rescale {
  double slope = 1, intercept = 0;  // the values the DS strings read back as
};

Rescale parsed(double slope, double intercept) {
  return {std::strtod(format_decimal_string(slope).c_str(), nullptr),
          std::strtod(format_decimal_string(intercept).c_str(), nullptr)};
}

// True when every sample is an integer in int16 range under r.
bool exact_under(const Volume& volume, const Rescale& r) {
  return std::visit(
      [&r](const auto& samples) {
        for (const auto x : samples) {
          const double s = (x - r.intercept) / r.slope;
          if (!(s >= -32768 && s <= 32767) || s != std::nearbyint(s) ||
              static_cast<float>(s * r.slope + r.intercept) != static_cast<float>(x))
            return false;
        }
        return true;
      },
      volume.samples);
}

Rescale choose_rescale(const Volume& volume, const DicomWriteOptions& o, const std::string& dir) {
  if (!(std::isfinite(o.rescale_slope) && o.rescale_slope != 0 && std::isfinite(o.rescale_intercept)))
    throw std::invalid_argument("rescale_slope: must be finite and non-zero, intercept finite");
  const Rescale given = parsed(o.rescale_slope, o.rescale_intercept);
  if (exact_under(volume, given)) return given;
  if (volume.type() == SampleType::Int16 || !o.quantize_float)
    throw IoError(dir, "samples are not integers in int16 range under RescaleSlope " +
                           format_decimal_string(given.slope) + ", RescaleIntercept " +
                           format_decimal_string(given.intercept));
  // Quantise: the sample range onto -32767..32767 (dicom_writer.h).
  const auto [lo, hi] = volume.range();
  if (!std::isfinite(lo) || !std::isfinite(hi)) throw IoError(dir, "non-finite samples");
  const double slope = hi > lo ? (double(hi) - double(lo)) / 65534.0 : 1.0;
  return parsed(slope, (double(lo) + double(hi)) / 2.0);
}

std::vector<Uint16> stored_slice(const Volume& volume, std::int64_t k, const Rescale& r) {
  const std::int64_t n = volume.dims[0] * volume.dims[1];
  std::vector<Uint16> out(n);
  for (std::int64_t p = 0; p < n; ++p) {
    const double s = std::nearbyint((volume.value(k * n + p) - r.intercept) / r.slope);
    out[p] = static_cast<Uint16>(static_cast<std::int16_t>(std::clamp(s, -32768.0, 32767.0)));
  }
  return out;
}

// File number (1-based) of each slice: identity, or a fixed Fisher-Yates
// permutation (splitmix64 stream) when shuffling.
std::vector<std::int64_t> file_numbers(std::int64_t n, bool shuffle) {
  std::vector<std::int64_t> p(n);
  std::iota(p.begin(), p.end(), 1);
  if (!shuffle) return p;
  std::uint64_t state = 0x5EED;
  for (std::int64_t i = n - 1; i > 0; --i) {
    std::uint64_t z = (state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    z ^= z >> 31;
    std::swap(p[i], p[z % static_cast<std::uint64_t>(i + 1)]);
  }
  return p;
}

// Attributes shared by every file of the series.
struct SeriesAttributes {
  std::string study_uid, series_uid, frame_uid, date, time;
};

void put(DcmDataset& ds, const DcmTagKey& tag, const std::string& value, const std::string& file) {
  const OFCondition c = ds.putAndInsertString(tag, value.c_str());
  if (c.bad()) throw IoError(file, std::string("cannot set a DICOM attribute: ") + c.text());
}

// Patient, general study, general series, frame of reference, equipment.
void put_series_modules(DcmDataset& ds, const SeriesAttributes& a, const DicomWriteOptions& o,
                        const std::string& f) {
  if (!o.specific_character_set.empty()) put(ds, DCM_SpecificCharacterSet, o.specific_character_set, f);
  put(ds, DCM_PatientName, "Phantom^Isocast", f);
  put(ds, DCM_PatientID, "ISOCAST-PHANTOM", f);
  put(ds, DCM_PatientBirthDate, "", f);
  put(ds, DCM_PatientSex, "O", f);
  put(ds, DCM_StudyInstanceUID, a.study_uid, f);
  put(ds, DCM_StudyDate, a.date, f);
  put(ds, DCM_StudyTime, a.time, f);
  put(ds, DCM_ReferringPhysicianName, "", f);
  put(ds, DCM_StudyID, "1", f);
  put(ds, DCM_AccessionNumber, "", f);
  put(ds, DCM_StudyDescription, "isocast phantom", f);
  put(ds, DCM_Modality, "CT", f);
  put(ds, DCM_SeriesInstanceUID, a.series_uid, f);
  put(ds, DCM_SeriesNumber, std::to_string(o.series_number), f);
  put(ds, DCM_SeriesDate, a.date, f);
  put(ds, DCM_SeriesTime, a.time, f);
  put(ds, DCM_SeriesDescription, o.series_description, f);
  put(ds, DCM_PatientPosition, "HFS", f);
  if (!o.body_part.empty()) put(ds, DCM_BodyPartExamined, o.body_part, f);
  put(ds, DCM_FrameOfReferenceUID, a.frame_uid, f);
  put(ds, DCM_PositionReferenceIndicator, "", f);
  put(ds, DCM_Manufacturer, "isocast", f);
  put(ds, DCM_ManufacturerModelName, "isocast phantom writer", f);
  put(ds, DCM_SoftwareVersions, "0.1.0", f);
}

// General image, image plane and CT image attributes of slice k.
void put_image_modules(DcmDataset& ds, const Volume& v, const SeriesGeometry& g,
                       const SeriesAttributes& a, const Rescale& r, std::int64_t k,
                       std::int64_t instance, const std::string& f) {
  put(ds, DCM_SOPClassUID, UID_CTImageStorage, f);
  put(ds, DCM_SOPInstanceUID, new_uid(SITE_INSTANCE_UID_ROOT), f);
  put(ds, DCM_ImageType, "DERIVED\\SECONDARY\\AXIAL", f);
  put(ds, DCM_InstanceNumber, std::to_string(instance), f);
  put(ds, DCM_AcquisitionNumber, "1", f);
  put(ds, DCM_ContentDate, a.date, f);
  put(ds, DCM_ContentTime, a.time, f);
  put(ds, DCM_BurnedInAnnotation, "NO", f);
  // Image plane (CONVENTIONS.md): IPP_k = M * (0, 0, k).
  const Vec3 ipp = v.affine.transform_point({0, 0, static_cast<double>(k)});
  put(ds, DCM_ImagePositionPatient, ds_list({ipp.x, ipp.y, ipp.z}), f);
  put(ds, DCM_ImageOrientationPatient, ds_list({g.x.x, g.x.y, g.x.z, g.y.x, g.y.y, g.y.z}), f);
  put(ds, DCM_PixelSpacing, ds_list({g.row_spacing, g.col_spacing}), f);
  put(ds, DCM_SliceThickness, format_decimal_string(g.slice_step), f);
  put(ds, DCM_SpacingBetweenSlices, format_decimal_string(g.slice_step), f);
  put(ds, DCM_SliceLocation, format_decimal_string(dot(ipp, g.normal)), f);
  if (std::abs(g.tilt_deg) > 1e-9) put(ds, DCM_GantryDetectorTilt, format_decimal_string(g.tilt_deg), f);
  // CT image.
  put(ds, DCM_KVP, "", f);
  put(ds, DCM_RescaleIntercept, format_decimal_string(r.intercept), f);
  put(ds, DCM_RescaleSlope, format_decimal_string(r.slope), f);
  if (v.modality == "CT") put(ds, DCM_RescaleType, "HU", f);
  if (v.window) {
    put(ds, DCM_WindowCenter, format_decimal_string(v.window->center), f);
    put(ds, DCM_WindowWidth, format_decimal_string(std::max(1.0, v.window->width)), f);
  }
}

// Image pixel module: signed 16-bit monochrome, rows j, columns i.
void put_pixels(DcmDataset& ds, const Volume& v, const Rescale& r, std::int64_t k, bool monochrome1,
                const std::string& f) {
  put(ds, DCM_PhotometricInterpretation, monochrome1 ? "MONOCHROME1" : "MONOCHROME2", f);
  bool ok = ds.putAndInsertUint16(DCM_SamplesPerPixel, 1).good() &&
            ds.putAndInsertUint16(DCM_Rows, static_cast<Uint16>(v.dims[1])).good() &&
            ds.putAndInsertUint16(DCM_Columns, static_cast<Uint16>(v.dims[0])).good() &&
            ds.putAndInsertUint16(DCM_BitsAllocated, 16).good() &&
            ds.putAndInsertUint16(DCM_BitsStored, 16).good() &&
            ds.putAndInsertUint16(DCM_HighBit, 15).good() &&
            ds.putAndInsertUint16(DCM_PixelRepresentation, 1).good();
  const std::vector<Uint16> px = stored_slice(v, k, r);
  ok = ok && ds.putAndInsertUint16Array(DCM_PixelData, px.data(), px.size()).good();
  if (!ok) throw IoError(f, "cannot set the DICOM pixel attributes");
}

SeriesAttributes series_attributes(const DicomWriteOptions& o) {
  SeriesAttributes a;
  a.study_uid = o.study_uid.empty() ? new_uid(SITE_STUDY_UID_ROOT) : o.study_uid;
  a.series_uid = o.series_uid.empty() ? new_uid(SITE_SERIES_UID_ROOT) : o.series_uid;
  a.frame_uid = new_uid(SITE_SERIES_UID_ROOT);
  const std::time_t now = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&now, &tm);
  char buf[16];
  std::strftime(buf, sizeof buf, "%Y%m%d", &tm);
  a.date = buf;
  std::strftime(buf, sizeof buf, "%H%M%S", &tm);
  a.time = buf;
  return a;
}

void check_writable(const Volume& volume, const std::filesystem::path& dir,
                    const DicomWriteOptions& o) {
  try {
    volume.validate();
  } catch (const std::invalid_argument& e) {
    throw IoError(dir.string(), e.what());
  }
  if (volume.dims[0] > 65535 || volume.dims[1] > 65535)
    throw IoError(dir.string(), "DICOM rows and columns are at most 65535");
  if (o.file_prefix.empty() || o.file_prefix.find('/') != std::string::npos)
    throw std::invalid_argument("file_prefix: must be non-empty and contain no '/'");
  if (!dcmDataDict.isDictionaryLoaded())
    throw IoError(dir.string(), "the DCMTK data dictionary is not loaded (set DCMDICTPATH)");
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec || !std::filesystem::is_directory(dir))
    throw IoError(dir.string(), "cannot create the output folder: " + ec.message());
}

}  // namespace

std::vector<std::filesystem::path> write_dicom_series(const Volume& volume,
                                                      const std::filesystem::path& dir,
                                                      const DicomWriteOptions& options) {
  check_writable(volume, dir, options);
  const SeriesGeometry geometry = series_geometry(volume.affine, dir.string());
  const Rescale rescale = choose_rescale(volume, options, dir.string());
  const SeriesAttributes attributes = series_attributes(options);
  const std::int64_t n = volume.dims[2];
  const std::vector<std::int64_t> numbers = file_numbers(n, options.shuffle_names);
  std::vector<std::filesystem::path> files;
  for (std::int64_t k = 0; k < n; ++k) {
    char name[64];
    std::snprintf(name, sizeof name, "_%04lld.dcm", static_cast<long long>(numbers[k]));
    const std::filesystem::path file = dir / (options.file_prefix + name);
    const std::string f = file.string();
    DcmFileFormat format;
    DcmDataset& ds = *format.getDataset();
    put_series_modules(ds, attributes, options, f);
    const std::int64_t instance = options.reverse_instance_numbers ? n - k : k + 1;
    put_image_modules(ds, volume, geometry, attributes, rescale, k, instance, f);
    put_pixels(ds, volume, rescale, k, options.monochrome1, f);
    const OFCondition c = format.saveFile(f.c_str(), EXS_LittleEndianExplicit);
    if (c.bad()) throw IoError(f, std::string("cannot write the DICOM file: ") + c.text());
    files.push_back(file);
  }
  return files;
}

}  // namespace isocast
