// Loading a series from an Orthanc server over its REST API: look the
// SeriesInstanceUID up, download every instance into a private temporary
// folder (never the data folder), load it with the DICOM loader, remove the
// folder again.
#pragma once

#include <string>

#include "io/progress.h"
#include "io/volume.h"

namespace isocast::server {

// base_url: "http://host:port" (no trailing path). Throws IoError naming
// the URL and the problem (unreachable, unknown series, bad answer).
Volume load_orthanc_series(const std::string& base_url, const std::string& series_uid,
                           Progress* progress);

}  // namespace isocast::server
