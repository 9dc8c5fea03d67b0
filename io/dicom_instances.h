// Files that carry one SOPInstanceUID are one instance (PS3.3 C.12.1.1.1):
// a series exported twice into one folder, or a CD copied next to its
// original, is the series once, not a two-point time series.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "io/dicom_file.h"

namespace isocast::dicom {

// What merging found, by SeriesInstanceUID.
struct InstanceNotes {
  std::map<std::string, std::vector<std::string>> warnings;  // repeats that were dropped
  std::map<std::string, std::vector<std::string>> problems;  // one UID, different instances
};

// Keeps the first file (in the order given) of each SOPInstanceUID and
// drops the later ones. A later file is the same instance when it has the
// same frames at the same positions with the same values after rescale
// (identical bytes, the usual copy, are compared without decoding);
// otherwise the series gets a problem naming both files and the UID. Files
// with a problem or without a SOPInstanceUID are left alone. Throws
// IoError (decode_frames) when a file cannot be decoded for the comparison.
InstanceNotes merge_instances(std::vector<FileInfo>& files);

}  // namespace isocast::dicom
