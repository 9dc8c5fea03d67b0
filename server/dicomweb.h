// Loading a series over DICOMweb WADO-RS (PS3.18, 10.4): one GET of
// {root}/studies/{study}/series/{series} with Accept: multipart/related;
// type="application/dicom"; transfer-syntax=* answers every instance as
// one part of a MIME multipart body (RFC 2046, 5.1), split here. The instances go through the
// same temporary folder and DICOM series assembly as the Orthanc REST
// source (server/orthanc.h InstanceFolder).
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <string_view>
#include <vector>

#include "core/progress.h"
#include "core/volume.h"
#include "server/config.h"

namespace isocast::server {

// The boundary parameter of a multipart Content-Type (quoted or not).
// Throws IoError(what, ...) when the type is not multipart/related or the
// boundary is missing or not 1 to 70 characters (RFC 2046, 5.1.1).
std::string multipart_boundary(const std::string& content_type, const std::string& what);

struct MimePart {
  std::string content_type;  // the part's Content-Type header ("" if none)
  std::string_view body;     // a view into the multipart body
};

// Splits a multipart body (RFC 2046, 5.1.1): preamble, parts introduced by
// "--boundary" lines, each with headers up to an empty line, a body up to
// CRLF "--boundary", ended by "--boundary--". Checks every length: a part
// whose Content-Length differs from its body, headers without their empty
// line, a missing close delimiter (truncated answer) or no part at all
// throw IoError(what, ...).
std::vector<MimePart> split_multipart(std::string_view body, const std::string& boundary,
                                      const std::string& what);

// What the DICOMweb server says of the series now: QIDO-RS GET
// {root}/studies/{study}/series/{series}/instances (application/dicom+json),
// the SOP Instance UIDs (0008,0018) and the answer's ETag and Last-Modified
// when given, as series_state (server/orthanc.h). Throws IoError when the
// server cannot be asked or does not answer QIDO-RS.
std::string dicomweb_series_state(const std::string& root, const std::string& study_uid,
                                  const std::string& series_uid, const SourceAuth& auth = {});

// QIDO-RS (PS3.18, 10.6): GET {root}{path}?{query} as
// application/dicom+json, the answer parsed with bounded nesting (an empty
// 204 answer is an empty list). `query` is already encoded. Throws IoError
// naming the URL when the server cannot be asked, answers another status,
// or answers something other than a JSON array.
nlohmann::json qido_get(const std::string& root, const std::string& path, const std::string& query,
                        const SourceAuth& auth = {});

// The Accept of a WADO-RS series retrieve: every instance as stored
// (transfer-syntax=*, PS3.18 8.7.3.5.2), not transcoded.
inline constexpr const char* kWadoAccept = "multipart/related; type=\"application/dicom\"; transfer-syntax=*";

// Streams the answer into a private temporary folder (server/orthanc.h
// InstanceFolder; progress by the bytes received), splits it there mapped,
// writes the instances beside it and loads them.
// root: "http://host:port/path" (the DICOMweb service root, e.g. Orthanc's
// ".../dicom-web"). Throws IoError naming the URL and the problem.
Volume load_dicomweb_series(const std::string& root, const std::string& study_uid,
                            const std::string& series_uid, Progress* progress, const SourceAuth& auth = {});

}  // namespace isocast::server
