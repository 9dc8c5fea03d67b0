#include "server/access_log.h"

#include <spdlog/logger.h>
#include <spdlog/pattern_formatter.h>
#include <spdlog/sinks/basic_file_sink.h>
#include <spdlog/sinks/stdout_sinks.h>

#include <cstdio>
#include <filesystem>
#include <random>

#include "io/error.h"

namespace isocast::server {
namespace {

bool id_char(unsigned char c) {
  return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || c == '-' || c == '_' ||
         c == '.' || c == ':' || c == '+' || c == '/' || c == '=' || c == '@';
}

// Printable ASCII but space, quotes and backslash as is; the rest %XX.
void append_encoded(std::string* out, const std::string& s) {
  static const char* hex = "0123456789ABCDEF";
  for (const char ch : s) {
    const auto c = static_cast<unsigned char>(ch);
    if (c > 0x20 && c < 0x7f && c != '"' && c != '\\') {
      out->push_back(ch);
    } else {
      out->push_back('%');
      out->push_back(hex[c >> 4]);
      out->push_back(hex[c & 15]);
    }
  }
}

}  // namespace

bool sane_request_id(const std::string& id) {
  if (id.empty() || id.size() > 128) return false;
  for (const char c : id)
    if (!id_char(static_cast<unsigned char>(c))) return false;
  return true;
}

std::string request_id(const std::string& from_client) {
  if (sane_request_id(from_client)) return from_client;
  thread_local std::mt19937_64 rng{std::random_device{}()};
  char buf[33];
  std::snprintf(buf, sizeof buf, "%016llx%016llx", static_cast<unsigned long long>(rng()),
                static_cast<unsigned long long>(rng()));
  return buf;
}

std::string loggable_target(const std::string& target) {
  std::string out;
  const auto q = target.find('?');
  append_encoded(&out, target.substr(0, q));
  if (q == std::string::npos) return out;
  out.push_back('?');
  const std::string query = target.substr(q + 1);
  for (std::size_t at = 0; at <= query.size();) {
    std::size_t amp = query.find('&', at);
    if (amp == std::string::npos) amp = query.size();
    const std::string pair = query.substr(at, amp - at);
    if (at > 0) out.push_back('&');
    append_encoded(&out, pair.substr(0, pair.find('=')));
    at = amp + 1;
  }
  return out;
}

std::string AccessLog::format(const AccessEntry& e) {
  std::string line = "method=";
  append_encoded(&line, e.method.empty() ? "-" : e.method);
  line += " path=";
  line += e.target.empty() ? "-" : loggable_target(e.target);
  line += " status=" + std::to_string(e.status) + " bytes=" + std::to_string(e.bytes);
  char ms[32];
  std::snprintf(ms, sizeof ms, "%.2f", e.ms);
  line += " ms=";
  line += ms;
  line += " id=";
  append_encoded(&line, e.id);
  line += " peer=";
  append_encoded(&line, e.peer.empty() ? "-" : e.peer);
  return line;
}

AccessLog::AccessLog(const std::string& spec) {
  if (spec.empty() || spec == "off") return;
  spdlog::sink_ptr sink;
  if (spec == "-") {
    sink = std::make_shared<spdlog::sinks::stderr_sink_mt>();
  } else {
    // spdlog would create missing folders: the log's folder must exist.
    const std::filesystem::path parent = std::filesystem::absolute(spec).parent_path();
    if (std::error_code ec; !std::filesystem::is_directory(parent, ec))
      throw IoError(spec, "access_log: the folder does not exist");
    try {
      sink = std::make_shared<spdlog::sinks::basic_file_sink_mt>(spec, false);
    } catch (const spdlog::spdlog_ex& e) {
      throw IoError(spec, std::string("access_log: cannot open the file for appending (") + e.what() + ")");
    }
  }
  // Not registered in spdlog's registry: each Server has its own.
  logger_ = std::make_shared<spdlog::logger>("access", std::move(sink));
  logger_->set_formatter(
      std::make_unique<spdlog::pattern_formatter>("%Y-%m-%dT%H:%M:%S.%eZ %v", spdlog::pattern_time_type::utc));
  logger_->set_level(spdlog::level::info);
  // Every line reaches the file at once (lost lines would hide requests).
  logger_->flush_on(spdlog::level::info);
}

AccessLog::~AccessLog() = default;

void AccessLog::write(const AccessEntry& e) {
  if (!logger_) return;
  const std::string line = format(e);
  logger_->log(spdlog::level::info, spdlog::string_view_t(line.data(), line.size()));
}

}  // namespace isocast::server
