#include "server/dicomweb.h"

#include <fcntl.h>
#include <httplib.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <cctype>
#include <memory>
#include <nlohmann/json.hpp>

#include "io/error.h"
#include "render/json_text.h"
#include "server/orthanc.h"
#include "server/source_auth.h"

namespace isocast::server {
namespace {

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

std::string trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return std::string(s);
}

// One parameter value of a header value ("a/b; k=v; k2=\"v2\"").
std::string header_param(const std::string& value, const std::string& name) {
  std::size_t at = value.find(';');
  while (at != std::string::npos) {
    const std::size_t next = value.find(';', at + 1);
    const std::string item = trim(std::string_view(value).substr(at + 1, next == std::string::npos ? std::string::npos : next - at - 1));
    const std::size_t eq = item.find('=');
    if (eq != std::string::npos && lower(trim(std::string_view(item).substr(0, eq))) == name) {
      std::string v = trim(std::string_view(item).substr(eq + 1));
      if (v.size() >= 2 && v.front() == '"' && v.back() == '"') v = v.substr(1, v.size() - 2);
      return v;
    }
    at = next;
  }
  return "";
}

// Headers of one part: "Name: value" lines, names case-insensitive.
struct PartHeaders {
  std::string content_type;
  bool has_length = false;
  std::size_t length = 0;
};

PartHeaders parse_part_headers(std::string_view block, const std::string& what, std::size_t part) {
  PartHeaders h;
  std::size_t at = 0;
  while (at < block.size()) {
    std::size_t end = block.find("\r\n", at);
    if (end == std::string_view::npos) end = block.size();
    const std::string_view line = block.substr(at, end - at);
    at = end + 2;
    const std::size_t colon = line.find(':');
    if (colon == std::string_view::npos)
      throw IoError(what, "multipart part " + std::to_string(part) + ": a header line without ':'");
    const std::string name = lower(trim(line.substr(0, colon)));
    const std::string value = trim(line.substr(colon + 1));
    if (name == "content-type") {
      h.content_type = value;
    } else if (name == "content-length") {
      if (value.empty() || value.size() > 19 || !std::all_of(value.begin(), value.end(), ::isdigit))
        throw IoError(what, "multipart part " + std::to_string(part) + ": bad Content-Length \"" + value + "\"");
      h.has_length = true;
      h.length = std::stoull(value);
    }
  }
  return h;
}

// "http://host:port/path" -> "http://host:port" and "/path" (no trailing '/').
void split_url(const std::string& url, std::string* origin, std::string* path) {
  const std::size_t scheme = url.find("://");
  if (scheme == std::string::npos) throw IoError(url, "not an http:// URL");
  const std::size_t slash = url.find('/', scheme + 3);
  *origin = url.substr(0, slash);
  *path = slash == std::string::npos ? "" : url.substr(slash);
  while (!path->empty() && path->back() == '/') path->pop_back();
}

// A UID: digits and dots only (PS3.5, 9.1), so it is safe in a URL path.
void check_uid(const std::string& uid, const std::string& what) {
  if (uid.empty() || uid.size() > 64 ||
      !std::all_of(uid.begin(), uid.end(), [](char c) { return c == '.' || (c >= '0' && c <= '9'); }))
    throw IoError(what, "not a DICOM UID (digits and dots, at most 64): \"" + uid + "\"");
}

// A client of the DICOMweb root for one series: its URL prefix, UIDs
// checked (they go into the path), timeouts in seconds.
struct SeriesClient {
  std::string origin, prefix;
  std::unique_ptr<httplib::Client> cli;
  SeriesClient(const std::string& root, const std::string& study, const std::string& series, int connect_s,
               int read_s, const SourceAuth& auth) {
    split_url(root, &origin, &prefix);
    check_uid(study, root + " (study)");
    check_uid(series, root + " (series)");
    cli = std::make_unique<httplib::Client>(origin);
    if (!cli->is_valid()) throw IoError(root, "not a valid DICOMweb URL");
    authorise(*cli, auth);
    cli->set_connection_timeout(connect_s, 0);
    cli->set_read_timeout(read_s, 0);
  }
};

}  // namespace

std::string multipart_boundary(const std::string& content_type, const std::string& what) {
  const std::string type = lower(trim(std::string_view(content_type).substr(0, content_type.find(';'))));
  if (type != "multipart/related")
    throw IoError(what, "expected a multipart/related answer, got \"" + content_type + "\"");
  const std::string b = header_param(content_type, "boundary");
  if (b.empty() || b.size() > 70) throw IoError(what, "the multipart answer has no valid boundary (1 to 70 characters)");
  return b;
}

std::vector<MimePart> split_multipart(std::string_view body, const std::string& boundary, const std::string& what) {
  const std::string dash = "--" + boundary;
  const std::string delimiter = "\r\n" + dash;
  // The first delimiter: at the very start, or after the preamble's CRLF.
  std::size_t at;
  if (body.substr(0, dash.size()) == dash) at = dash.size();
  else if (const std::size_t d = body.find(delimiter); d != std::string_view::npos) at = d + delimiter.size();
  else throw IoError(what, "the multipart answer holds no boundary line");
  std::vector<MimePart> parts;
  for (;;) {
    // After a delimiter: "--" closes; else transport padding, then CRLF.
    if (body.substr(at, 2) == "--") break;
    while (at < body.size() && (body[at] == ' ' || body[at] == '\t')) ++at;
    if (body.substr(at, 2) != "\r\n") throw IoError(what, "multipart: a boundary line is not followed by CRLF");
    at += 2;
    const std::size_t part = parts.size();
    // Headers up to the empty line (none at all: the body starts at once).
    std::size_t header_end = at;
    if (body.substr(at, 2) != "\r\n") {
      header_end = body.find("\r\n\r\n", at);
      if (header_end == std::string_view::npos)
        throw IoError(what, "multipart part " + std::to_string(part) + ": headers without their empty line");
      header_end += 2;
    }
    const PartHeaders h = parse_part_headers(body.substr(at, header_end - at - (header_end > at ? 2 : 0)), what, part);
    const std::size_t start = header_end + 2;
    // The body ends at the next delimiter; a Content-Length must end it
    // exactly there.
    std::size_t end = std::string_view::npos;
    if (h.has_length) {
      if (h.length > body.size() - std::min(body.size(), start) ||
          body.substr(start + h.length, delimiter.size()) != delimiter)
        throw IoError(what, "multipart part " + std::to_string(part) + ": Content-Length " + std::to_string(h.length) +
                                " does not end at a boundary (truncated or wrong length)");
      end = start + h.length;
    } else {
      end = body.find(delimiter, start);
    }
    if (end == std::string_view::npos || start > body.size())
      throw IoError(what, "multipart part " + std::to_string(part) + ": truncated (no closing boundary)");
    parts.push_back({h.content_type, body.substr(start, end - start)});
    at = end + delimiter.size();
  }
  if (parts.empty()) throw IoError(what, "the multipart answer holds no part");
  return parts;
}

nlohmann::json qido_get(const std::string& root, const std::string& path, const std::string& query,
                        const SourceAuth& auth) {
  std::string origin, prefix;
  split_url(root, &origin, &prefix);
  httplib::Client cli(origin);
  if (!cli.is_valid()) throw IoError(root, "not a valid DICOMweb URL");
  authorise(cli, auth);
  cli.set_connection_timeout(5, 0);
  cli.set_read_timeout(30, 0);
  const std::string target = prefix + path + (query.empty() ? "" : "?" + query);
  const auto r = cli.Get(target.c_str(), {{"Accept", "application/dicom+json"}});
  if (!r) throw IoError(origin + target, "the DICOMweb server did not answer (" + httplib::to_string(r.error()) + ")");
  if (r->status == 204 || (r->status == 200 && r->body.empty())) return nlohmann::json::array();
  if (r->status != 200) throw IoError(origin + target, "the DICOMweb server answered HTTP " + std::to_string(r->status));
  nlohmann::json list;
  try {
    list = parse_json(r->body, "QIDO-RS answer");
  } catch (const std::invalid_argument& e) {
    throw IoError(origin + target, e.what());
  }
  if (!list.is_array()) throw IoError(origin + target, "the QIDO-RS answer is not a JSON array");
  return list;
}

std::string dicomweb_series_state(const std::string& root, const std::string& study, const std::string& series,
                                  const SourceAuth& auth) {
  SeriesClient c(root, study, series, 5, 10, auth);
  const std::string& origin = c.origin;
  const std::string& prefix = c.prefix;
  httplib::Client& cli = *c.cli;
  const std::string path = prefix + "/studies/" + study + "/series/" + series + "/instances";
  const auto r = cli.Get(path.c_str(), {{"Accept", "application/dicom+json"}});
  if (!r || r->status != 200) throw IoError(origin + path, "no QIDO-RS answer");
  nlohmann::json list;
  try {
    list = parse_json(r->body, "QIDO-RS answer");  // nesting bounded: a source's answer is input too
  } catch (const std::invalid_argument& e) {
    throw IoError(origin + path, e.what());
  }
  if (!list.is_array() || list.empty()) throw IoError(origin + path, "the QIDO-RS answer lists no instance");
  std::vector<std::string> uids;
  for (const nlohmann::json& i : list) {
    const nlohmann::json* v = i.is_object() && i.contains("00080018") ? &i["00080018"] : nullptr;
    if (!v || !v->is_object() || !v->contains("Value") || !(*v)["Value"].is_array() || (*v)["Value"].empty() ||
        !(*v)["Value"][0].is_string())
      throw IoError(origin + path, "an instance without SOPInstanceUID (0008,0018)");
    uids.push_back((*v)["Value"][0].get<std::string>());
  }
  std::string extra;
  if (r->has_header("ETag")) extra += ", ETag " + r->get_header_value("ETag");
  if (r->has_header("Last-Modified")) extra += ", Last-Modified " + r->get_header_value("Last-Modified");
  return series_state(std::move(uids), extra);
}

namespace {

// A file mapped read-only (the WADO-RS answer, split in place).
struct MappedFile {
  explicit MappedFile(const std::filesystem::path& file) {
    const int fd = ::open(file.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) throw IoError(file.string(), "cannot open the retrieved answer");
    struct stat st {};
    if (::fstat(fd, &st) == 0 && st.st_size > 0) {
      size = static_cast<std::size_t>(st.st_size);
      void* p = ::mmap(nullptr, size, PROT_READ, MAP_PRIVATE, fd, 0);
      data = p == MAP_FAILED ? nullptr : static_cast<const char*>(p);
    }
    ::close(fd);
    if (size > 0 && !data) throw IoError(file.string(), "cannot map the retrieved answer");
  }
  ~MappedFile() {
    if (data) ::munmap(const_cast<char*>(data), size);
  }
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;
  std::string_view view() const { return {data, size}; }
  const char* data = nullptr;
  std::size_t size = 0;
};

}  // namespace

Volume load_dicomweb_series(const std::string& root, const std::string& study, const std::string& series,
                            Progress* progress, const SourceAuth& auth) {
  SeriesClient c(root, study, series, 10, 300, auth);
  const std::string& origin = c.origin;
  const std::string& prefix = c.prefix;
  httplib::Client& cli = *c.cli;
  const std::string path = prefix + "/studies/" + study + "/series/" + series;
  const std::string what = origin + path;
  report(progress, 0, "retrieving the series (WADO-RS)");
  // The answer streams into the private folder, not into memory, then is
  // split in place (mapped); the instances are written beside it.
  InstanceFolder dir;
  const std::filesystem::path answer = dir.path() / "wado-rs.answer";
  std::ofstream out(answer, std::ios::binary);
  int status = 0;
  std::string content_type;
  std::uint64_t received = 0;
  bool write_failed = false;
  // transfer-syntax=*: the instances as stored (PS3.18 8.7.3.5.2), else
  // Orthanc (and others) transcode every one to Explicit VR Little Endian.
  const auto r = cli.Get(
      path.c_str(), {{"Accept", kWadoAccept}},
      [&](const httplib::Response& head) {
        status = head.status;
        content_type = head.get_header_value("Content-Type");
        return status == 200;
      },
      [&](const char* data, std::size_t n) {
        out.write(data, static_cast<std::streamsize>(n));
        received += n;
        write_failed = !out;
        return !write_failed;
      },
      [&](std::uint64_t current, std::uint64_t total) {
        const std::string mb = std::to_string(current / (1024 * 1024));
        report(progress, total > 0 ? 0.6 * static_cast<double>(current) / total : 0,
               "retrieving the series (WADO-RS): " + mb + " MB");
        return true;
      });
  out.close();
  if (write_failed || (r && !out)) throw IoError(answer.string(), "cannot write the retrieved answer");
  if (status != 0 && status != 200)
    throw IoError(what, "the DICOMweb server answered HTTP " + std::to_string(status));
  if (!r) throw IoError(what, "the DICOMweb server did not answer (" + httplib::to_string(r.error()) + ")");
  const std::string boundary = multipart_boundary(content_type, what);
  {
    const MappedFile mapped(answer);
    const std::vector<MimePart> parts = split_multipart(mapped.view(), boundary, what);
    for (std::size_t i = 0; i < parts.size(); ++i) {
      const std::string type = lower(parts[i].content_type.substr(0, parts[i].content_type.find(';')));
      if (!type.empty() && trim(type) != "application/dicom")
        throw IoError(what, "multipart part " + std::to_string(i) + " is \"" + parts[i].content_type +
                                "\", not application/dicom");
      dir.add(parts[i].body);
      report(progress, 0.6 + 0.2 * (i + 1) / parts.size(), "writing instances");
    }
  }
  std::filesystem::remove(answer);
  Volume v = dir.load(series, progress);
  report(progress, 1, "loaded");
  return v;
}

}  // namespace isocast::server
