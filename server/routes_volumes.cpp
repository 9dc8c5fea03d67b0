// Volumes: GET /v1/volumes, GET /v1/volumes/{id}, POST /v1/volumes (a file
// or folder of the data root, an Orthanc series, a DICOMweb series).

#include "server/server_impl.h"

#include <httplib.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/error.h"
#include "server/dicomweb.h"
#include "server/orthanc.h"
#include "server/paths.h"
#include "server/route_alias.h"
#include "server/series_list.h"

namespace isocast::server {

namespace fs = std::filesystem;

// ---------------------------------------------------------------------------
// Volumes

json volume_summary(const VolumeSnapshot& v) {
  json j{{"id", v.id},       {"name", v.name},         {"source", v.source},
         {"status", to_string(v.state)}, {"progress", v.progress}, {"stage", v.stage}};
  if (v.state == LoadState::Failed || v.state == LoadState::Gone) j["error"] = v.error;
  if (v.state == LoadState::Loading && v.bytes_total > 0)
    j["bytes"] = {{"read", v.bytes_read}, {"total", v.bytes_total}, {"per_second", v.bytes_per_second}};
  if (v.state == LoadState::Ready) j["memory_bytes"] = v.bytes;
  return j;
}

void Server::Impl::get_volumes(const httplib::Request&, httplib::Response& res) {
  json list = json::array();
  for (const VolumeSnapshot& v : volumes.list()) list.push_back(volume_summary(v));
  send_json(res, list);
}

void Server::Impl::get_volume(const httplib::Request& req, httplib::Response& res) {
  const std::string id = req.matches[1];
  if (const std::string gone = volumes.verify(id); !gone.empty()) throw HttpError(410, gone, "id");
  if (!volumes.request_load(id)) throw too_many_loading();
  VolumeSnapshot v;
  if (!volumes.find(id, &v)) throw HttpError(404, "no volume with id \"" + id + "\"", "id");
  json j = volume_summary(v);
  if (v.info) {
    const VolumeInfo& info = *v.info;
    j["dims"] = info.dims;
    j["spacing"] = {info.spacing.x, info.spacing.y, info.spacing.z};
    j["affine"] = mat_json(info.affine);
    j["modality"] = info.modality;
    j["series_uid"] = info.series_uid ? json(*info.series_uid) : json(nullptr);
    j["study_uid"] = info.study_uid ? json(*info.study_uid) : json(nullptr);
    j["series_number"] = info.series_number ? json(*info.series_number) : json(nullptr);
    j["monochrome1"] = info.invert_display;
    j["description"] = info.description;
    j["sample_type"] = info.sample_type;
    j["warnings"] = info.warnings;
    j["default_iso"] = info.default_iso;
    j["histogram"] = {{"min", info.histogram.min}, {"max", info.histogram.max},
                      {"bins", info.histogram.bins}};
    if (info.has_window) j["window"] = {{"center", info.window_center}, {"width", info.window_width}};
  }
  send_json(res, j);
}

// A client's path (the "path" field, or GET /v1/series?path=) resolved
// inside the data folder; refusals name `field`.
fs::path Server::Impl::confined(const std::string& rel, const std::string& field) const {
  if (!config.data) throw HttpError(403, field + ": the server has no data folder (--data)", field);
  std::filesystem::path resolved;
  switch (confine(*config.data, rel, &resolved)) {
    case PathCheck::Invalid:
      throw HttpError(400, field + ": must be a relative path inside the data folder", field);
    case PathCheck::Outside:
      throw HttpError(403, field + ": leads outside the data folder", field);
    case PathCheck::Missing:
      throw HttpError(404, field + ": no such file or folder in the data folder", field);
    case PathCheck::Ok:
      break;
  }
  return resolved;
}

// The series of a file or folder under the data root, headers only; with
// `unreadable`, the files too broken to tell their series ("path: problem").
std::vector<NumberedSeries> Server::Impl::series_of(const fs::path& resolved,
                                                    std::vector<std::string>* unreadable) const {
  LoadOptions options;
  options.root = data_root.get();
  try {
    std::vector<NumberedSeries> list = list_series(resolved, options, unreadable);
    if (unreadable)
      for (std::string& u : *unreadable) u = data_root->relative_message(u);
    for (NumberedSeries& n : list) {
      for (std::string& w : n.info.warnings) w = data_root->relative_message(w);
      for (std::string& p : n.info.problems) p = data_root->relative_message(p);
    }
    return list;
  } catch (const IoError& e) {
    throw IoError("", data_root->relative_message(e.what()));
  }
}

// GET /v1/series?path=REL: {"series": [entries of `isocast info --json`
// plus "number"]}, ordered by SeriesNumber; no samples are loaded.
void Server::Impl::get_series(const httplib::Request& req, httplib::Response& res) {
  for (const auto& [key, value] : req.params)
    if (key != "path") throw HttpError(400, key + ": unknown query parameter", key);
  if (!req.has_param("path")) throw HttpError(400, "path: required (GET /v1/series?path=REL)", "path");
  const fs::path resolved = confined(req.get_param_value("path"), "path");
  std::vector<std::string> unreadable;
  const std::vector<NumberedSeries> list = series_of(resolved, &unreadable);
  json out = json::array();
  for (const NumberedSeries& n : list) out.push_back(series_json(n.info, n.number));
  // For the viewer's study browser: the folder's subfolders and NIfTI/NRRD files (names, sorted).
  std::vector<std::string> folders, volume_files;
  std::error_code ec;
  if (fs::is_directory(resolved, ec))
    for (const fs::directory_entry& e : fs::directory_iterator(resolved, ec)) {
      const std::string name = e.path().filename().string();
      if (name.empty() || name[0] == '.') continue;
      if (e.is_directory(ec)) folders.push_back(name);
      else
        for (const char* ext : {".nii", ".nii.gz", ".nrrd", ".nhdr", ".hdr"})
          if (name.size() > std::strlen(ext) && name.compare(name.size() - std::strlen(ext), std::string::npos, ext) == 0) {
            volume_files.push_back(name);
            break;
          }
    }
  std::sort(folders.begin(), folders.end());
  std::sort(volume_files.begin(), volume_files.end());
  send_json(res, {{"series", out}, {"unreadable", unreadable}, {"folders", folders}, {"volume_files", volume_files}});
}

// "series": "UID" or {"number": N}, "volume_index", "allow_nonuniform" of
// a path's POST /v1/volumes; a number is resolved to its UID here.
LoadChoice Server::Impl::load_choice(const json& j, const fs::path& resolved) const {
  LoadChoice c;
  if (j.contains("volume_index")) {
    const json& v = j["volume_index"];
    if (!v.is_number_integer() || v.get<std::int64_t>() < 0 || v.get<std::int64_t>() > 1000000)
      throw HttpError(400, "volume_index: must be an integer from 0 (the volume of a 4D file or time series)",
                      "volume_index");
    c.volume_index = v.get<int>();
  }
  if (j.contains("allow_nonuniform")) {
    if (!j["allow_nonuniform"].is_boolean())
      throw HttpError(400, "allow_nonuniform: must be true or false", "allow_nonuniform");
    c.allow_nonuniform = j["allow_nonuniform"].get<bool>();
  }
  if (!j.contains("series")) return c;
  const json& s = j["series"];
  if (s.is_string()) {
    const std::string uid = s.get<std::string>();
    // A UID (digits and dots, at most 64), or io's "UID#2" for a part of one.
    const std::string base = uid.substr(0, uid.find('#'));
    const std::string part = uid.find('#') == std::string::npos ? "1" : uid.substr(uid.find('#') + 1);
    if (base.empty() || base.size() > 64 || base.find_first_not_of("0123456789.") != std::string::npos ||
        part.empty() || part.find_first_not_of("0123456789") != std::string::npos)
      throw HttpError(400, "series: not a SeriesInstanceUID (digits and dots, at most 64; \"UID#2\" for a part)",
                      "series");
    c.series_uid = uid;
    return c;
  }
  if (!s.is_object()) throw HttpError(400, "series: must be a SeriesInstanceUID or {\"number\": N}", "series");
  only_keys(s, "series", {"number"});
  if (!s.contains("number") || !s["number"].is_number_integer())
    throw HttpError(400, "series.number: must be an integer (the SeriesNumber)", "series.number");
  try {
    c.series_uid = series_uid_of_number(series_of(resolved), s["number"].get<long>());
  } catch (const std::invalid_argument& e) {
    throw HttpError(404, e.what(), "series.number");
  }
  return c;
}

void Server::Impl::post_volume(const httplib::Request& req, httplib::Response& res) {
  const json j = parse_body(req);
  only_keys(j, "", {"path", "orthanc", "dicomweb", "series", "volume_index", "allow_nonuniform"});
  if (j.contains("orthanc") + j.contains("path") + j.contains("dicomweb") > 1)
    throw HttpError(400, "body: give one of \"path\", \"orthanc\" and \"dicomweb\"", "body");
  if (!j.contains("path"))
    for (const char* k : {"series", "volume_index", "allow_nonuniform"})
      if (j.contains(k)) throw HttpError(400, std::string(k) + ": only with \"path\"", k);
  if (j.contains("orthanc")) return post_orthanc_volume(j["orthanc"], res);
  if (j.contains("dicomweb")) return post_dicomweb_volume(j["dicomweb"], res);
  const fs::path resolved = confined(get_string(j, "path", true), "path");
  const LoadChoice choice = load_choice(j, resolved);
  // One id per file, however the path was spelled.
  const fs::path root = fs::weakly_canonical(*config.data);
  const std::string id = volumes.add_file(resolved, resolved.lexically_relative(root).generic_string(), choice);
  send_added(id, res);
}

// The answer to a POST /v1/volumes: the volume's summary, 200 when ready,
// 202 while it loads, 503 when max_volumes volumes are all still loading
// (nothing queued: it loads when asked again).
void Server::Impl::send_added(const std::string& id, httplib::Response& res) {
  // POST /v1/volumes/{vid} (server/route_alias.h): not loaded here unless the source still gives {vid}.
  if (!path_volume_allows(id))
    throw HttpError(409, "volume: the source now gives volume \"" + id + "\", not \"" + path_volume() +
                             "\" (it changed): POST /v1/volumes/" + id + " for the new data", "volume", "volume_changed");
  VolumeSnapshot v;
  volumes.find(id, &v);
  if (v.state == LoadState::Unloaded && !volumes.request_load(id)) throw too_many_loading();
  volumes.find(id, &v);
  send_json(res, volume_summary(v), v.state == LoadState::Ready ? 200 : 202);
}

// {"orthanc": {"url": ..., "series": UID}}: only from the configured server.
void Server::Impl::post_orthanc_volume(const json& o, httplib::Response& res) {
  if (!o.is_object()) throw HttpError(400, "orthanc: must be an object", "orthanc");
  only_keys(o, "orthanc", {"url", "series"});
  if (config.orthanc.empty())
    throw HttpError(403, "orthanc: the server has no Orthanc source (--orthanc)", "orthanc");
  std::string url = config.orthanc;
  while (url.size() > 1 && url.back() == '/') url.pop_back();
  if (o.contains("url")) {
    std::string asked = get_string(o, "url", false);
    while (asked.size() > 1 && asked.back() == '/') asked.pop_back();
    if (asked != url) throw HttpError(403, "orthanc.url: only the configured Orthanc server", "orthanc.url");
  }
  if (!o.contains("series") || !o["series"].is_string() || o["series"].get<std::string>().empty())
    throw HttpError(400, "orthanc.series: a SeriesInstanceUID is required", "orthanc.series");
  const std::string uid = o["series"];
  // The id keys on the series' instances and LastUpdate as Orthanc says now
  // (none when it cannot be asked: the load then reports why).
  std::string state;
  try {
    state = orthanc_series_state(url, uid, config.source_auth);
  } catch (const IoError&) {
  }
  const std::string id = "o-" + hex64(fnv1a(url + "\n" + uid + "\n" + state)).substr(0, 12);
  const std::string key = "orthanc\n" + url + "\n" + uid;
  const std::string got = volumes.add_source(
      id, "Orthanc series " + uid, "orthanc",
      [url, uid, state, auth = config.source_auth](Progress* p) { return load_orthanc_series(url, uid, p, state, auth); },
      key, state);
  send_added(got, res);
}

std::string without_trailing_slash(std::string url) {
  while (url.size() > 1 && url.back() == '/') url.pop_back();
  return url;
}

// {"dicomweb": {"url": ..., "study": UID, "series": UID}}: WADO-RS, only
// from the configured DICOMweb root (or the Orthanc server's /dicom-web).
void Server::Impl::post_dicomweb_volume(const json& d, httplib::Response& res) {
  if (!d.is_object()) throw HttpError(400, "dicomweb: must be an object", "dicomweb");
  only_keys(d, "dicomweb", {"url", "study", "series"});
  const std::string root = dicomweb_root("dicomweb");
  if (d.contains("url") && without_trailing_slash(get_string(d, "url", false)) != root)
    throw HttpError(403, "dicomweb.url: only the configured DICOMweb server", "dicomweb.url");
  std::string uids[2];
  const char* keys[2] = {"study", "series"};
  for (int k = 0; k < 2; ++k) {
    const std::string field = std::string("dicomweb.") + keys[k];
    if (!d.contains(keys[k]) || !d[keys[k]].is_string() || d[keys[k]].get<std::string>().empty())
      throw HttpError(400, field + ": a UID is required", field);
    uids[k] = d[keys[k]];
    if (uids[k].size() > 64 || uids[k].find_first_not_of("0123456789.") != std::string::npos)
      throw HttpError(400, field + ": not a DICOM UID (digits and dots, at most 64)", field);
  }
  const std::string study = uids[0], series = uids[1];
  // The id keys on the SOP Instance UIDs and the ETag / Last-Modified of a
  // QIDO-RS answer (none when the server does not answer QIDO-RS).
  std::string state;
  try {
    state = dicomweb_series_state(root, study, series, config.source_auth);
  } catch (const IoError&) {
  }
  const std::string id = "w-" + hex64(fnv1a(root + "\n" + study + "\n" + series + "\n" + state)).substr(0, 12);
  const std::string key = "dicomweb\n" + root + "\n" + study + "\n" + series;
  const std::string got = volumes.add_source(id, "DICOMweb series " + series, "dicomweb", [root, study, series, auth = config.source_auth](Progress* p) {
    return load_dicomweb_series(root, study, series, p, auth);
  }, key, state);
  send_added(got, res);
}

// Renders, frames, projections and shells of a volume whose source changed.
void Server::Impl::drop_volume(const std::string& id) {
  render_cache.erase_if([&](const std::string&, const RenderPtr& e) { return e->volume == id; });
  const std::string prefix = id + "\n";
  shell_cache.erase_if([&](const std::string& key, const ShellPtr&) { return key.rfind(prefix, 0) == 0; });
}

// The volume, Ready and with its source unchanged (a stat of its files).
VolumeSnapshot Server::Impl::ready_volume(const std::string& id, bool check) {
  if (const std::string gone = check ? volumes.verify(id) : ""; !gone.empty())
    throw HttpError(410, "volume: " + gone, "volume");
  VolumeSnapshot v;
  if (!volumes.find(id, &v)) throw HttpError(404, "volume: no volume with id \"" + id + "\"", "volume");
  if (v.state == LoadState::Gone) throw HttpError(410, "volume: " + v.error, "volume");
  if (v.state == LoadState::Unloaded && !volumes.request_load(id)) throw too_many_loading();
  if (v.state == LoadState::Failed) throw HttpError(422, "volume: failed to load: " + v.error, "volume");
  if (v.state != LoadState::Ready)
    throw HttpError(409, "volume: still loading (GET /v1/volumes/" + id + " reports progress)", "volume");
  return v;
}

}  // namespace isocast::server
