// The access log (config `access_log`): one line per answered request,
// written with spdlog. What a line holds, and what it never holds:
//
//   2026-12-18T02:30:00.123Z method=GET path=/v1/renders/0123456789abcdef/depth?x&y
//       status=200 bytes=87 ms=1.42 id=5f0c... peer=127.0.0.1
//
// (one line). The path keeps the query's keys and drops their values (a
// value may be a patient ID, `GET /v1/studies?PatientID=...`); bodies and
// headers (tokens) are never logged. Bytes outside printable ASCII, spaces
// and quotes are percent-encoded, so one request is one line whatever its
// target holds. Times are UTC.
#pragma once

#include <memory>
#include <string>

namespace spdlog {
class logger;
}

namespace isocast::server {

// The request id answered as X-Request-Id: the client's own when it is
// sane (1 to 128 characters of letters, digits and - _ . : + / = @), else
// a new one (32 hex digits, random).
std::string request_id(const std::string& from_client);
bool sane_request_id(const std::string& id);

// "/a/b?k=v&flag&x=1" -> "/a/b?k&flag&x", percent-encoding what is not
// printable ASCII (and space, '"', '\\', '%' of a malformed escape stays).
std::string loggable_target(const std::string& target);

struct AccessEntry {
  std::string method, target, id, peer;  // target as sent (loggable_target is applied)
  int status = 0;
  std::size_t bytes = 0;                 // body bytes of the answer
  double ms = 0;                         // first byte of the request to the answer written
};

class AccessLog {
 public:
  // spec: "" or "off": nothing; "-": stderr; else a file, appended to
  // (created if missing). IoError when the file cannot be opened.
  explicit AccessLog(const std::string& spec);
  ~AccessLog();
  AccessLog(const AccessLog&) = delete;
  AccessLog& operator=(const AccessLog&) = delete;
  bool enabled() const { return logger_ != nullptr; }
  void write(const AccessEntry& e);
  // The line write() logs after its timestamp (for the tests).
  static std::string format(const AccessEntry& e);

 private:
  std::shared_ptr<spdlog::logger> logger_;
};

}  // namespace isocast::server
