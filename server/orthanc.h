// Loading a series from an Orthanc server over its REST API: look the
// SeriesInstanceUID up, download every instance into a private temporary
// folder (never the data folder), load it with the DICOM loader, remove the
// folder again.
#pragma once

#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include "core/progress.h"
#include "core/volume.h"
#include "server/config.h"

namespace isocast::server {

// Downloaded DICOM instances of one series, each written as a file into a
// private temporary folder (mode 0700, never the data folder) that is
// removed when this object goes, also when loading fails; then loaded with
// the DICOM series assembly of the loader (io/load.h). Shared by the
// Orthanc REST and the DICOMweb sources.
class InstanceFolder {
 public:
  InstanceFolder();  // IoError when the folder cannot be made
  ~InstanceFolder();
  InstanceFolder(const InstanceFolder&) = delete;
  InstanceFolder& operator=(const InstanceFolder&) = delete;

  void add(std::string_view dicom_bytes);  // IoError when it cannot be written
  int count() const { return count_; }
  // The series with this SeriesInstanceUID among the instances. Only its
  // reservation (Progress::reserve, from the scan) goes to `progress`: the
  // download reported the rest.
  Volume load(const std::string& series_uid, Progress* progress = nullptr) const;
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
  int count_ = 0;
};

// A remote series' state as its id keys on it: "N instances #hash" of the
// sorted instance ids (Orthanc's, which derive from the UIDs, or the SOP
// Instance UIDs), then `extra` (", LastUpdate ...", ", ETag ...").
std::string series_state(std::vector<std::string> instance_ids, const std::string& extra);

// What Orthanc says of the series now (GET /series/{id}: its Instances
// and LastUpdate), as series_state. Throws IoError when Orthanc cannot be
// asked or has no such series.
std::string orthanc_series_state(const std::string& base_url, const std::string& series_uid,
                                 const SourceAuth& auth = {});

// base_url: "http://host:port" (no trailing path). Throws IoError naming
// the URL and the problem (unreachable, unknown series, bad answer), and
// when `expected_state` is given and the series downloaded is no longer in
// that state (changed since its id was given).
Volume load_orthanc_series(const std::string& base_url, const std::string& series_uid,
                           Progress* progress, const std::string& expected_state = "",
                           const SourceAuth& auth = {});

}  // namespace isocast::server
