// Writes a Volume as a CT Image Storage series with DCMTK (one file per
// slice), valid for dciodvfy. Used for phantoms and the DICOM loader tests.
#pragma once

#include <filesystem>
#include <string>

#include "io/volume.h"

namespace isocast {

struct DicomWriteOptions {
  std::string series_uid;        // empty: a fresh UID
  std::string study_uid;         // empty: a fresh UID
  std::string series_description = "isocast phantom";
  std::string file_prefix = "IM";  // files are PREFIX_0001.dcm ...
  bool shuffle_names = false;    // file names not in slice order
  bool reverse_instance_numbers = false;
  double rescale_slope = 1.0;     // stored = (value - intercept) / slope
  double rescale_intercept = 0.0;
};

// The affine may be oblique or sheared (gantry tilt): IOP comes from its
// first two columns, IPP from each slice's origin. Throws IoError.
void write_dicom_series(const Volume& volume, const std::filesystem::path& dir,
                        const DicomWriteOptions& options = {});

}  // namespace isocast
