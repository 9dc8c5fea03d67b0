// Studies of the configured DICOMweb source (--dicomweb, or --orthanc's
// /dicom-web) by QIDO-RS (PS3.18, 10.6): GET /v1/studies and
// GET /v1/studies/{study}/series. Only the query keys QIDO-RS defines for
// studies (PS3.18, table 10.6.1-5: the study-level attributes matched, plus
// limit, offset, fuzzymatching) are forwarded; any other is refused.

#include "server/server_impl.h"

#include <httplib.h>

#include <algorithm>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/error.h"
#include "server/dicomweb.h"

namespace isocast::server {

namespace {

const char* const kStudyKeys[] = {"PatientID",       "PatientName",   "PatientBirthDate",      "StudyDate",
                                  "StudyTime",       "AccessionNumber", "ModalitiesInStudy",   "StudyInstanceUID",
                                  "StudyID",         "ReferringPhysicianName", "StudyDescription", "limit",
                                  "offset",          "fuzzymatching"};

// The first value of a DICOM JSON attribute (PS3.18, F.2) as text: a
// string, a number, or a person name's Alphabetic group; "" when absent.
std::string first_value(const json& item, const char* tag) {
  if (!item.is_object() || !item.contains(tag) || !item[tag].is_object()) return "";
  const json& a = item[tag];
  if (!a.contains("Value") || !a["Value"].is_array() || a["Value"].empty()) return "";
  const json& v = a["Value"][0];
  if (v.is_string()) return v.get<std::string>();
  if (v.is_number_integer()) return std::to_string(v.get<long long>());
  if (v.is_number()) return json(v.get<double>()).dump();
  if (v.is_object() && v.contains("Alphabetic") && v["Alphabetic"].is_string()) return v["Alphabetic"].get<std::string>();
  return "";
}

std::vector<std::string> all_values(const json& item, const char* tag) {
  std::vector<std::string> out;
  if (!item.is_object() || !item.contains(tag) || !item[tag].is_object() || !item[tag].contains("Value") ||
      !item[tag]["Value"].is_array())
    return out;
  for (const json& v : item[tag]["Value"])
    if (v.is_string()) out.push_back(v.get<std::string>());
  return out;
}

json number_or_null(const std::string& s) {
  if (s.empty() || s.size() > 9 || s.find_first_not_of("0123456789") != std::string::npos) return nullptr;
  return std::stol(s);
}

}  // namespace

// The DICOMweb root studies are asked from; 403 when there is none.
std::string Server::Impl::dicomweb_root(const std::string& field) const {
  std::string root = config.dicomweb;
  if (root.empty() && !config.orthanc.empty()) root = without_trailing_slash(config.orthanc) + "/dicom-web";
  if (root.empty())
    throw HttpError(403, field + ": the server has no DICOMweb source (--dicomweb or --orthanc)", field);
  return without_trailing_slash(root);
}

// GET /v1/studies?PatientID=&StudyDate=&ModalitiesInStudy=...:
// [{"study", "patient_id", "patient_name", "date", "description",
// "accession", "modalities", "series"}] as the source's QIDO-RS answers.
void Server::Impl::get_studies(const httplib::Request& req, httplib::Response& res) {
  const std::string root = dicomweb_root("studies");
  std::string query;
  for (const auto& param : req.params) {
    const std::string& key = param.first;
    const std::string& value = param.second;
    if (std::none_of(std::begin(kStudyKeys), std::end(kStudyKeys), [&](const char* k) { return key == k; }))
      throw HttpError(400, key + ": not a QIDO-RS study query key", key);
    if (value.size() > 256) throw HttpError(400, key + ": at most 256 characters", key);
    query += (query.empty() ? "" : "&") + key + "=" + httplib::detail::encode_query_param(value);
  }
  json out = json::array();
  try {
    for (const json& s : qido_get(root, "/studies", query, config.source_auth))
      out.push_back({{"study", first_value(s, "0020000D")},
                     {"patient_id", first_value(s, "00100020")},
                     {"patient_name", first_value(s, "00100010")},
                     {"date", first_value(s, "00080020")},
                     {"description", first_value(s, "00081030")},
                     {"accession", first_value(s, "00080050")},
                     {"modalities", all_values(s, "00080061")},
                     {"series", number_or_null(first_value(s, "00201206"))}});
  } catch (const IoError& e) {
    throw HttpError(502, std::string("studies: ") + e.what(), "studies");
  }
  send_json(res, {{"studies", out}});
}

// GET /v1/studies/{study}/series: [{"uid", "number", "modality",
// "description", "instances"}] ordered by SeriesNumber; each loads with
// POST /v1/volumes {"dicomweb": {"study", "series"}}.
void Server::Impl::get_study_series(const httplib::Request& req, httplib::Response& res) {
  const std::string study = req.matches[1];
  if (study.size() > 64) throw HttpError(400, "study: not a DICOM UID (digits and dots, at most 64)", "study");
  const std::string root = dicomweb_root("study");
  if (!req.params.empty()) throw HttpError(400, req.params.begin()->first + ": unknown query parameter", req.params.begin()->first);
  json out = json::array();
  try {
    for (const json& s : qido_get(root, "/studies/" + study + "/series", "", config.source_auth))
      out.push_back({{"uid", first_value(s, "0020000E")},
                     {"number", number_or_null(first_value(s, "00200011"))},
                     {"modality", first_value(s, "00080060")},
                     {"description", first_value(s, "0008103E")},
                     {"instances", number_or_null(first_value(s, "00201209"))}});
  } catch (const IoError& e) {
    throw HttpError(502, std::string("study: ") + e.what(), "study");
  }
  std::stable_sort(out.begin(), out.end(), [](const json& a, const json& b) {
    if (a["number"].is_null() != b["number"].is_null()) return !a["number"].is_null();
    return !a["number"].is_null() && a["number"].get<long>() < b["number"].get<long>();
  });
  send_json(res, {{"study", study}, {"series", out}});
}

}  // namespace isocast::server
