// Writes a Volume as a CT Image Storage series with DCMTK (one file per
// slice), valid for dciodvfy. Used for phantoms and the DICOM loader tests.
//
// What is written (Explicit VR Little Endian, one file per slice k):
// - the full CT Image IOD: patient (a fake phantom patient, "Phantom^Isocast",
//   ID "ISOCAST-PHANTOM"), study, series, frame of reference, equipment,
//   general image, image plane, image pixel, CT image, VOI LUT (when the
//   volume has a window) and SOP common modules; Modality is always "CT";
// - geometry from the affine (CONVENTIONS.md): X = normalised column 0,
//   Y = normalised column 1, ImageOrientationPatient = X\Y,
//   PixelSpacing = |column 1| \ |column 0|, ImagePositionPatient of slice k
//   = M * (0, 0, k), SliceThickness = SpacingBetweenSlices = |column 2 . N|
//   with N = X x Y. When column 2 is not along N (a gantry-tilted, sheared
//   affine) GantryDetectorTilt is the angle between them in degrees, positive
//   when column 2 leans towards +Y of the image. Decimal strings are the
//   shortest that read back to the same double, within the 16 characters a
//   DS allows (so decimal spacings and origins round-trip exactly).
// - samples as signed 16-bit, stored = (value - intercept) / slope.
//   int16 volumes: every stored value must be an integer in int16 range
//   under the given slope/intercept, else IoError.
//   float volumes: written exactly when the same holds; otherwise, with
//   quantize_float, slope and intercept are chosen from the sample range
//   [lo, hi]: intercept = (lo + hi) / 2, slope = (hi - lo) / 65534, so the
//   stored values span -32767..32767 and the error is at most slope / 2 =
//   (hi - lo) / 131068; without quantize_float, IoError.
// The affine's first two columns must be orthogonal (DICOM cannot say
// otherwise); rows and columns at most 65535.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "core/volume.h"

namespace isocast {

struct DicomWriteOptions {
  std::string series_uid;        // empty: a fresh UID
  std::string study_uid;         // empty: a fresh UID
  std::string series_description = "isocast phantom";
  // SpecificCharacterSet (0008,0005), written when not empty:
  // series_description's bytes are taken as they are, in that set.
  std::string specific_character_set;
  long series_number = 1;         // SeriesNumber (0020,0011)
  bool monochrome1 = false;       // PhotometricInterpretation MONOCHROME1 (same values, display inverted)
  std::string file_prefix = "IM";  // files are PREFIX_0001.dcm ...
  bool shuffle_names = false;    // file names not in slice order (a fixed permutation)
  bool reverse_instance_numbers = false;  // InstanceNumber n - k instead of k + 1
  double rescale_slope = 1.0;     // stored = (value - intercept) / slope
  double rescale_intercept = 0.0;
  bool quantize_float = true;     // see above; false: refuse inexact float volumes
  // BodyPartExamined: an unpaired part, so no Laterality is due (dciodvfy).
  std::string body_part = "HEAD";
};

// The affine may be oblique or sheared (gantry tilt): IOP comes from its
// first two columns, IPP from each slice's origin. Throws IoError.
// Returns the files written, in slice order (k = 0 first).
std::vector<std::filesystem::path> write_dicom_series(const Volume& volume,
                                                      const std::filesystem::path& dir,
                                                      const DicomWriteOptions& options = {});

// The shortest decimal string of at most 16 characters (a DICOM DS) that
// reads back as v, or the closest one that fits. Exposed for the tests.
std::string format_decimal_string(double v);

}  // namespace isocast
