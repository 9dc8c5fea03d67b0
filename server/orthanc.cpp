#include "server/orthanc.h"
#include "server/source_auth.h"

#include <httplib.h>
#include <stdlib.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <system_error>

#include "io/error.h"
#include "io/load.h"
#include "render/json_text.h"

namespace isocast::server {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

std::string fetch(httplib::Client& cli, const std::string& url, const std::string& path,
                  const std::string* post_body = nullptr) {
  auto r = post_body ? cli.Post(path.c_str(), *post_body, "text/plain") : cli.Get(path.c_str());
  if (!r) throw IoError(url + path, "Orthanc did not answer (" + httplib::to_string(r.error()) + ")");
  if (r->status != 200) throw IoError(url + path, "Orthanc answered HTTP " + std::to_string(r->status));
  return r->body;
}

json fetch_json(httplib::Client& cli, const std::string& url, const std::string& path,
                const std::string* post_body = nullptr) {
  try {
    return parse_json(fetch(cli, url, path, post_body), "Orthanc's answer");
  } catch (const std::invalid_argument&) {
    throw IoError(url + path, "Orthanc's answer is not JSON");
  }
}

// Orthanc's own id of the series with this SeriesInstanceUID.
std::string series_id(httplib::Client& cli, const std::string& url, const std::string& uid) {
  const json hits = fetch_json(cli, url, "/tools/lookup", &uid);
  if (hits.is_array())
    for (const json& h : hits)
      if (h.value("Type", "") == "Series" && h.contains("ID") && h["ID"].is_string()) return h["ID"];
  throw IoError(url, "Orthanc has no series with SeriesInstanceUID " + uid);
}

std::string state_of(const json& series, const std::string& url) {
  if (!series.contains("Instances") || !series["Instances"].is_array())
    throw IoError(url, "the series lists no instances");
  std::vector<std::string> ids;
  for (const json& i : series["Instances"])
    if (i.is_string()) ids.push_back(i);
  const std::string last = series.contains("LastUpdate") && series["LastUpdate"].is_string()
                               ? ", LastUpdate " + series["LastUpdate"].get<std::string>()
                               : "";
  return series_state(std::move(ids), last);
}

}  // namespace

std::string series_state(std::vector<std::string> ids, const std::string& extra) {
  std::sort(ids.begin(), ids.end());
  std::uint64_t h = 1469598103934665603ull;
  for (const std::string& id : ids)
    for (const char c : id + "\n") h = (h ^ static_cast<unsigned char>(c)) * 1099511628211ull;
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(h));
  return std::to_string(ids.size()) + " instances #" + hex + extra;
}

std::string orthanc_series_state(const std::string& url, const std::string& uid, const SourceAuth& auth) {
  httplib::Client cli(url);
  if (!cli.is_valid()) throw IoError(url, "not a valid Orthanc URL");
  authorise(cli, auth);
  cli.set_connection_timeout(5, 0);
  cli.set_read_timeout(10, 0);
  const std::string id = series_id(cli, url, uid);
  return state_of(fetch_json(cli, url, "/series/" + id), url + "/series/" + id);
}

// A fresh private folder under the system temporary folder.
InstanceFolder::InstanceFolder() {
  std::string templ = (fs::temp_directory_path() / "isocast-orthanc-XXXXXX").string();
  if (!mkdtemp(templ.data())) throw IoError(templ, "cannot create a temporary folder");
  path_ = templ;
}

InstanceFolder::~InstanceFolder() {
  std::error_code ec;
  fs::remove_all(path_, ec);
}

void InstanceFolder::add(std::string_view bytes) {
  const fs::path file = path_ / ("i" + std::to_string(count_) + ".dcm");
  std::ofstream out(file, std::ios::binary);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  if (!out) throw IoError(file.string(), "cannot write a downloaded instance");
  ++count_;
}

namespace {
// Passes on only Progress::reserve.
class ReserveOnly : public Progress {
 public:
  explicit ReserveOnly(Progress* to) : to_(to) {}
  void update(double, std::string_view) override {}
  void reserve(std::uint64_t bytes) override { report_reserve(to_, bytes); }

 private:
  Progress* to_;
};
}  // namespace

Volume InstanceFolder::load(const std::string& series_uid, Progress* progress) const {
  ReserveOnly reserve(progress);
  LoadOptions options;
  options.series_uid = series_uid;
  options.progress = &reserve;
  return load_volume(path_, options);
}

Volume load_orthanc_series(const std::string& url, const std::string& uid, Progress* progress,
                           const std::string& expected_state, const SourceAuth& auth) {
  httplib::Client cli(url);
  if (!cli.is_valid()) throw IoError(url, "not a valid Orthanc URL");
  authorise(cli, auth);
  cli.set_connection_timeout(10, 0);
  cli.set_read_timeout(120, 0);
  report(progress, 0, "looking up the series");
  const std::string id = series_id(cli, url, uid);
  const json series = fetch_json(cli, url, "/series/" + id);
  if (!series.contains("Instances") || !series["Instances"].is_array() || series["Instances"].empty())
    throw IoError(url + "/series/" + id, "the series lists no instances");
  if (const std::string now = state_of(series, url + "/series/" + id); !expected_state.empty() && now != expected_state)
    throw IoError(url + "/series/" + id, "the series changed since its id was given (then: " + expected_state +
                                             "; now: " + now + "): POST /v1/volumes again");
  // Download every instance, then load the folder like a local series.
  InstanceFolder dir;
  const json& instances = series["Instances"];
  for (std::size_t i = 0; i < instances.size(); ++i) {
    if (!instances[i].is_string()) throw IoError(url + "/series/" + id, "bad instance list");
    const std::string iid = instances[i];
    dir.add(fetch(cli, url, "/instances/" + iid + "/file"));
    report(progress, 0.8 * (i + 1) / instances.size(), "downloading instances");
  }
  Volume v = dir.load(uid, progress);
  report(progress, 1, "loaded");
  return v;
}

}  // namespace isocast::server
