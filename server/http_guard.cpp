#include "server/http_guard.h"

#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <memory>
#include <nlohmann/json.hpp>
#include <system_error>
#include <thread>
#include <vector>

#include "server/access_log.h"
#include "server/connection.h"
#include "server/route_alias.h"

namespace isocast::server {
namespace {

using Clock = std::chrono::steady_clock;

Clock::time_point after(double seconds) {
  return Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
}

// Set on the accept thread while it refuses a connection past max_connections.
thread_local bool t_over_capacity = false;
// The socket whose request this thread is handling (connection_socket).
thread_local int t_socket = -1;
// Connection threads started and not yet ended: counted down as a thread's
// last act, after its task (and every buffer of the connection) is gone.
std::atomic<std::int64_t> g_connection_threads{0};

// Once the server stops, reads and idle waits end within this.
constexpr double kStopGraceS = 1.0;
constexpr std::size_t kReadChunk = 64 * 1024;
constexpr std::size_t kMaxChunkLine = 1024;

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t");
  if (b == std::string::npos) return "";
  return s.substr(b, s.find_last_not_of(" \t") - b + 1);
}

const char* reason(int status) {
  switch (status) {
    case 400: return "Bad Request";
    case 408: return "Request Timeout";
    case 413: return "Payload Too Large";
    case 415: return "Unsupported Media Type";
    case 431: return "Request Header Fields Too Large";
    case 501: return "Not Implemented";
    case 503: return "Service Unavailable";
    default: return "Error";
  }
}

// A refusal made here, in the service's JSON error shape, closing the connection.
std::string refusal(int status, const std::string& message, const std::string& field, const std::string& node,
                    const std::string& id) {
  const nlohmann::json body{{"error", message}, {"field", field.empty() ? nlohmann::json(nullptr) : nlohmann::json(field)}};
  const std::string text = body.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  std::string r = "HTTP/1.1 " + std::to_string(status) + " " + reason(status) + "\r\n";
  r += "Content-Type: application/json\r\nContent-Length: " + std::to_string(text.size()) + "\r\n";
  if (!node.empty()) r += "X-Isocast-Node: " + node + "\r\n";
  r += "X-Request-Id: " + id + "\r\n";
  if (status == 503) r += "Retry-After: 1\r\n";
  r += "Connection: close\r\n\r\n" + text;
  return r;
}

// The request as read: its head split into lines, the framing headers
// found, the decoded body.
struct Head {
  std::string request_line, method, target, path;  // target: path and query
  std::vector<std::string> lines;  // header lines, kept as sent
  bool chunked = false, has_length = false, expect_continue = false;
  std::uint64_t length = 0;
};

// One rebuilt request in memory; the answer is buffered for writing after
// the worker is released. Reports the connection's real addresses.
class RequestStream final : public httplib::Stream {
 public:
  RequestStream(const std::string& request, socket_t sock, const std::string& peer, int peer_port,
                const std::string& local, int local_port)
      : in_(request), sock_(sock), peer_(peer), local_(local), peer_port_(peer_port), local_port_(local_port) {}
  bool is_readable() const override { return pos_ < in_.size(); }
  bool is_writable() const override { return true; }
  ssize_t read(char* ptr, size_t size) override {
    const std::size_t n = std::min(size, in_.size() - pos_);
    std::memcpy(ptr, in_.data() + pos_, n);
    pos_ += n;
    return static_cast<ssize_t>(n);
  }
  ssize_t write(const char* ptr, size_t size) override {
    out_.append(ptr, size);
    return static_cast<ssize_t>(size);
  }
  void get_remote_ip_and_port(std::string& ip, int& port) const override {
    ip = peer_;
    port = peer_port_;
  }
  void get_local_ip_and_port(std::string& ip, int& port) const override {
    ip = local_;
    port = local_port_;
  }
  socket_t socket() const override { return sock_; }
  std::string& answer() { return out_; }

 private:
  const std::string& in_;
  std::size_t pos_ = 0;
  std::string out_;
  socket_t sock_;
  std::string peer_, local_;
  int peer_port_, local_port_;
};

// The answer with X-Isocast-Node and X-Request-Id after its status line.
void add_node_header(std::string* answer, const std::string& node, const std::string& id) {
  std::string lines = "X-Request-Id: " + id + "\r\n";
  if (!node.empty()) lines = "X-Isocast-Node: " + node + "\r\n" + lines;
  const auto eol = answer->find("\r\n");
  if (eol != std::string::npos) answer->insert(eol + 2, lines);
}

// The status of an answer ("HTTP/1.1 200 OK") and its body's bytes.
int answer_status(const std::string& answer) {
  return answer.size() > 12 ? std::atoi(answer.c_str() + 9) : 0;
}
std::size_t answer_body_bytes(const std::string& answer) {
  const auto end = answer.find("\r\n\r\n");
  return end == std::string::npos ? 0 : answer.size() - end - 4;
}

// The value of a header among the lines of a request's head ("" when absent).
std::string header_value(const std::vector<std::string>& lines, const std::string& name) {
  for (const std::string& l : lines) {
    const auto colon = l.find(':');
    if (colon != std::string::npos && lower(l.substr(0, colon)) == name) return trim(l.substr(colon + 1));
  }
  return "";
}

// True when the answer's head says Connection: close.
bool answer_closes(const std::string& answer) {
  const std::string head = lower(answer.substr(0, answer.find("\r\n\r\n")));
  return head.find("\r\nconnection: close") != std::string::npos;
}

}  // namespace

// ---------------------------------------------------------------------------
// A thread per connection, at most `max` at once; past that the connection
// is refused on the accept thread (process_and_close_socket sees
// t_over_capacity). shutdown() waits for every connection thread.

class GuardedServer::ConnectionThreads final : public httplib::TaskQueue {
 public:
  explicit ConnectionThreads(int max) : max_(max) {}
  void enqueue(std::function<void()> fn) override {
    auto task = std::make_shared<std::function<void()>>(std::move(fn));
    {
      std::lock_guard lock(mutex_);
      if (running_ < max_) {
        ++running_;
        try {
          ++g_connection_threads;
          std::thread([this, task]() mutable {
            (*task)();
            task.reset();
            {
              std::lock_guard done(mutex_);
              if (--running_ == 0) idle_.notify_all();
            }
            --g_connection_threads;
          }).detach();
          return;
        } catch (const std::system_error&) {  // no thread to be had: refuse
          --g_connection_threads;
          --running_;
        }
      }
    }
    t_over_capacity = true;
    (*task)();
    t_over_capacity = false;
  }
  void shutdown() override {
    std::unique_lock lock(mutex_);
    idle_.wait(lock, [&] { return running_ == 0; });
  }

 private:
  const int max_;
  std::mutex mutex_;
  std::condition_variable idle_;
  int running_ = 0;
};

// ---------------------------------------------------------------------------
// One connection: requests read whole under deadlines, then handled.

class GuardedServer::Connection {
 public:
  Connection(GuardedServer& server, socket_t sock) : server_(server), sock_(sock) {}

  enum class Read { Ok, Closed, Timeout };

  void serve(const std::string& peer, int peer_port, const std::string& local, int local_port) {
    const GuardLimits& lim = server_.limits_;
    for (std::size_t served = 0; served < server_.keep_alive_max_count_; ++served) {
      // Wait for the request's first byte (idle keep-alive), then its head.
      auto until = after(lim.idle_timeout_s);
      if (in_.empty() && fill(&until) != Read::Ok) return;
      entry_ = AccessEntry{};
      entry_.peer = peer;
      t0_ = Clock::now();
      Head head;
      int status = 0;
      std::string why, field = "body";
      until = after(lim.header_timeout_s);
      const Read got = read_head(&until, &head, &status, &why);
      entry_.method = head.method;
      entry_.target = head.target;
      entry_.id = request_id(header_value(head.lines, "x-request-id"));
      if (got == Read::Closed) return;
      if (got == Read::Timeout) {
        ++server_.timeouts_;
        return refuse(408, "the request's headers did not arrive within header_timeout_s", "");
      }
      if (status) return refuse(status, why, status == 413 ? "body" : "");
      // The body, decoded and bounded.
      if (head.expect_continue && (head.chunked || head.length > 0)) {
        const std::string go = "HTTP/1.1 100 Continue\r\n\r\n";
        if (!write_all(go)) return;
      }
      std::string body;
      until = after(lim.body_timeout_s);
      const Read b = head.chunked ? read_chunked(&until, &body, &status, &why) : read_length(&until, head.length, &body);
      if (b == Read::Closed) return;
      if (b == Read::Timeout) {
        ++server_.timeouts_;
        return refuse(408, "the request body did not arrive within body_timeout_s", "body");
      }
      if (status) return refuse(status, why, field);
      // The volume id in the path (server/route_alias.h): routed as the
      // unprefixed route, the body's "volume" checked or inserted.
      const RouteRewrite alias = rewrite_volume_route(head.method, head.target, body);
      if (alias.status) return refuse(alias.status, alias.error, alias.field);
      if (alias.rewritten) {
        head.request_line = head.method + " " + alias.target + head.request_line.substr(head.request_line.rfind(' '));
        head.path = alias.target.substr(0, alias.target.find('?'));
      }
      if (alias.body_changed) {
        body = alias.body;
        head.has_length = true;
      }
      // The request as httplib reads it: Content-Length framing, no coding.
      std::string request = head.request_line + "\r\n";
      for (const std::string& line : head.lines) request += line + "\r\n";
      if (head.chunked || head.has_length) request += "Content-Length: " + std::to_string(body.size()) + "\r\n";
      request += "\r\n";
      request += body;
      body.clear();
      bool ok = false, closed = false;
      std::string answer;
      {
        RequestStream stream(request, sock_, peer, peer_port, local, local_port);
        const bool priority = server_.priority_paths_.count(head.path) > 0;
        if (!priority) server_.acquire_worker();
        struct Release {
          GuardedServer* s;
          ~Release() {
            if (s) s->release_worker();
          }
        } release{priority ? nullptr : &server_};
        const bool last = served + 1 == server_.keep_alive_max_count_;
        t_socket = sock_;
        set_path_volume(alias.volume);
        ok = server_.handle(stream, last, closed);
        set_path_volume("");
        t_socket = -1;
        answer = std::move(stream.answer());
      }
      add_node_header(&answer, server_.node_name_, entry_.id);
      const bool written = write_all(answer);
      entry_.status = answer_status(answer);
      entry_.bytes = answer_body_bytes(answer);
      entry_.ms = std::chrono::duration<double, std::milli>(Clock::now() - t0_).count();
      server_.log(entry_);
      if (!written || !ok || closed || answer_closes(answer)) return;
    }
  }

  // Answers `status` and closes; reads what the client still sends for a
  // moment, so it sees the answer rather than a reset.
  void refuse(int status, const std::string& message, const std::string& field) {
    if (status != 408) ++server_.refusals_;
    if (entry_.id.empty()) entry_.id = request_id("");
    const std::string answer = refusal(status, message, field, server_.node_name_, entry_.id);
    write_all(answer);
    entry_.status = status;
    entry_.bytes = answer_body_bytes(answer);
    entry_.ms = std::chrono::duration<double, std::milli>(Clock::now() - t0_).count();
    server_.log(entry_);
    ::shutdown(sock_, SHUT_WR);
    auto until = after(kStopGraceS);
    in_.clear();
    while (fill(&until) == Read::Ok) in_.clear();
  }

 private:
  // Receives more bytes into in_, waiting until *until (brought forward
  // once the server stops).
  Read fill(Clock::time_point* until) {
    for (;;) {
      if (server_.stopped()) *until = std::min(*until, after(kStopGraceS));
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(*until - Clock::now()).count();
      if (left <= 0) return Read::Timeout;
      pollfd p{sock_, POLLIN, 0};
      const int n = ::poll(&p, 1, static_cast<int>(std::min<long long>(left, 100)));
      if (n < 0 && errno != EINTR) return Read::Closed;
      if (n <= 0) continue;
      char buf[kReadChunk];
      const ssize_t got = ::recv(sock_, buf, sizeof buf, MSG_DONTWAIT);
      if (got > 0) {
        in_.append(buf, static_cast<std::size_t>(got));
        return Read::Ok;
      }
      if (got == 0) return Read::Closed;
      if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) return Read::Closed;
    }
  }

  // The next line of in_ (without CRLF or LF), reading more as needed;
  // *too_long when it passes `max` bytes.
  Read line(Clock::time_point* until, std::size_t max, std::string* out, bool* too_long) {
    for (std::size_t from = 0;;) {
      const auto nl = in_.find('\n', from);
      if (nl != std::string::npos) {
        *out = in_.substr(0, nl > 0 && in_[nl - 1] == '\r' ? nl - 1 : nl);
        in_.erase(0, nl + 1);
        return Read::Ok;
      }
      if (in_.size() > max) {
        *too_long = true;
        return Read::Ok;
      }
      from = in_.size();
      if (const Read r = fill(until); r != Read::Ok) return r;
    }
  }

  Read read_head(Clock::time_point* until, Head* h, int* status, std::string* why) {
    const std::size_t max = server_.limits_.max_header_bytes;
    std::size_t used = 0;
    bool too_long = false;
    std::string l;
    // Empty lines before the request line are ignored (RFC 9112 2.2).
    do {
      if (const Read r = line(until, max, &l, &too_long); r != Read::Ok) return r;
    } while (l.empty() && !too_long && (used += 2) < max);
    h->request_line = l;
    for (;;) {
      used += l.size() + 2;
      if (too_long || used > max) {
        *status = 431;
        *why = "the request line and headers exceed " + std::to_string(max) + " bytes";
        return Read::Ok;
      }
      if (const Read r = line(until, max, &l, &too_long); r != Read::Ok) return r;
      if (l.empty() && !too_long) break;
      if (!too_long) h->lines.push_back(l);
    }
    return check_head(h, status, why);
  }

  // The framing and coding headers: what the body is and whether it is taken.
  Read check_head(Head* h, int* status, std::string* why) {
    const auto sp1 = h->request_line.find(' '), sp2 = h->request_line.rfind(' ');
    if (sp1 == std::string::npos || sp2 == sp1) {
      *status = 400;
      *why = "malformed request line";
      return Read::Ok;
    }
    h->method = h->request_line.substr(0, sp1);
    h->target = h->request_line.substr(sp1 + 1, sp2 - sp1 - 1);
    h->path = h->target.substr(0, h->target.find('?'));
    std::vector<std::string> kept;
    int lengths = 0, codings = 0;
    for (const std::string& line : h->lines) {
      const auto colon = line.find(':');
      if (colon == std::string::npos || colon == 0 || line.find_first_of(" \t") < colon) {
        *status = 400;
        *why = "malformed header line";
        return Read::Ok;
      }
      const std::string name = lower(line.substr(0, colon)), value = trim(line.substr(colon + 1));
      if (name == "content-length") {
        if (value.empty() || value.size() > 19 || value.find_first_not_of("0123456789") != std::string::npos) {
          *status = 400;
          *why = "Content-Length: not a number";
          return Read::Ok;
        }
        const std::uint64_t n = std::stoull(value);
        if (lengths++ > 0 && n != h->length) {
          *status = 400;
          *why = "Content-Length: two different lengths";
          return Read::Ok;
        }
        h->length = n;
        h->has_length = true;
      } else if (name == "transfer-encoding") {
        ++codings;
        if (lower(value) != "chunked") {
          *status = 501;
          *why = "Transfer-Encoding: only chunked is understood";
          return Read::Ok;
        }
        h->chunked = true;
      } else if (name == "content-encoding") {
        if (lower(value) != "identity") {
          *status = 415;
          *why = "Content-Encoding: request bodies are not decoded (send them uncompressed)";
          return Read::Ok;
        }
      } else if (name == "expect") {
        h->expect_continue = lower(value) == "100-continue";
      } else {
        kept.push_back(line);
      }
    }
    if (codings > 1) {
      *status = 400;
      *why = "Transfer-Encoding: given twice";
    } else if (h->chunked && h->has_length) {
      *status = 400;
      *why = "Content-Length and Transfer-Encoding together";
    } else if (h->length > static_cast<std::uint64_t>(server_.limits_.max_body_bytes)) {
      *status = 413;
      *why = "the request body is too large (max_body_bytes)";
    }
    h->lines = std::move(kept);
    return Read::Ok;
  }

  Read read_length(Clock::time_point* until, std::uint64_t n, std::string* body) {
    while (in_.size() < n)
      if (const Read r = fill(until); r != Read::Ok) return r;
    body->assign(in_, 0, n);
    in_.erase(0, n);
    return Read::Ok;
  }

  // RFC 9112 7.1: chunk-size [; ext] CRLF data CRLF ... 0 CRLF trailers CRLF.
  Read read_chunked(Clock::time_point* until, std::string* body, int* status, std::string* why) {
    const auto max = static_cast<std::uint64_t>(server_.limits_.max_body_bytes);
    auto bad = [&](const char* what) {
      *status = 400;
      *why = std::string("chunked body: ") + what;
      return Read::Ok;
    };
    for (;;) {
      std::string l;
      bool too_long = false;
      if (const Read r = line(until, kMaxChunkLine, &l, &too_long); r != Read::Ok) return r;
      if (too_long) return bad("chunk-size line too long");
      const std::string hex = trim(l.substr(0, l.find(';')));
      if (hex.empty() || hex.size() > 15 || hex.find_first_not_of("0123456789abcdefABCDEF") != std::string::npos)
        return bad("malformed chunk size");
      const std::uint64_t size = std::stoull(hex, nullptr, 16);
      if (size == 0) break;
      if (body->size() + size > max) {
        *status = 413;
        *why = "the request body is too large (max_body_bytes)";
        return Read::Ok;
      }
      while (in_.size() < size + 2)
        if (const Read r = fill(until); r != Read::Ok) return r;
      if (in_.compare(size, 2, "\r\n") != 0) return bad("chunk not followed by CRLF");
      body->append(in_, 0, size);
      in_.erase(0, size + 2);
    }
    // Trailer fields are read and dropped, bounded like headers.
    std::size_t trailers = 0;
    for (;;) {
      std::string l;
      bool too_long = false;
      if (const Read r = line(until, kMaxChunkLine, &l, &too_long); r != Read::Ok) return r;
      if (too_long || (trailers += l.size() + 2) > server_.limits_.max_header_bytes) return bad("trailers too long");
      if (l.empty()) return Read::Ok;
    }
  }

  bool write_all(const std::string& bytes) {
    const auto until = after(server_.limits_.write_timeout_s);
    for (std::size_t sent = 0; sent < bytes.size();) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(until - Clock::now()).count();
      if (left <= 0) return false;
      pollfd p{sock_, POLLOUT, 0};
      const int n = ::poll(&p, 1, static_cast<int>(std::min<long long>(left, 1000)));
      if (n < 0 && errno != EINTR) return false;
      if (n <= 0) continue;
      const ssize_t w = ::send(sock_, bytes.data() + sent, bytes.size() - sent, MSG_NOSIGNAL | MSG_DONTWAIT);
      if (w > 0) sent += static_cast<std::size_t>(w);
      else if (w < 0 && errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) return false;
    }
    return true;
  }

  GuardedServer& server_;
  socket_t sock_;
  std::string in_;  // received, not yet consumed (pipelined requests)
  AccessEntry entry_;  // the request being served, for its access-log line
  Clock::time_point t0_ = Clock::now();  // its first byte
};

// ---------------------------------------------------------------------------

GuardedServer::GuardedServer(GuardLimits limits) : limits_(limits) {
  new_task_queue = [this] { return new ConnectionThreads(limits_.max_connections + 16); };
  set_payload_max_length(static_cast<std::size_t>(limits_.max_body_bytes));
  // What the Keep-Alive header announces.
  set_keep_alive_timeout(std::max<time_t>(1, static_cast<time_t>(limits_.idle_timeout_s)));
}

GuardedServer::~GuardedServer() = default;

void GuardedServer::widen_backlog() {
  if (svr_sock_ != INVALID_SOCKET) ::listen(svr_sock_, SOMAXCONN);
}

void GuardedServer::set_priority_path(const std::string& path) { priority_paths_.insert(path); }

void GuardedServer::set_node_name(const std::string& name) { node_name_ = name; }

void GuardedServer::set_access_log(AccessLog* log) { access_log_ = log; }

void GuardedServer::log(const AccessEntry& e) {
  if (access_log_) access_log_->write(e);
}

int GuardedServer::connection_socket() { return t_socket; }

GuardCounters GuardedServer::counters() const {
  GuardCounters c;
  {
    std::lock_guard lock(mutex_);
    c.connections_open = open_;
    c.workers_busy = busy_;
  }
  c.connections_total = total_;
  c.connection_threads = g_connection_threads.load();
  c.connections_refused = refused_;
  c.timeouts = timeouts_;
  c.refusals = refusals_;
  return c;
}

const char* GuardedServer::admit(const std::string& peer) {
  std::lock_guard lock(mutex_);
  if (open_ >= limits_.max_connections) return "too many connections (max_connections)";
  int& mine = per_client_[peer];
  if (mine >= limits_.max_connections_per_client)
    return "too many connections from this address (max_connections_per_client)";
  ++mine;
  ++open_;
  return nullptr;
}

void GuardedServer::release(const std::string& peer) {
  std::lock_guard lock(mutex_);
  if (--per_client_[peer] <= 0) per_client_.erase(peer);
  --open_;
}

void GuardedServer::acquire_worker() {
  std::unique_lock lock(mutex_);
  worker_cv_.wait(lock, [&] { return busy_ < limits_.workers; });
  ++busy_;
}

void GuardedServer::release_worker() {
  {
    std::lock_guard lock(mutex_);
    --busy_;
  }
  worker_cv_.notify_one();
}

bool GuardedServer::handle(httplib::Stream& stream, bool close_connection, bool& connection_closed) {
  return process_request(stream, close_connection, connection_closed, nullptr);
}

bool GuardedServer::process_and_close_socket(socket_t sock) {
  ++total_;
  std::string peer, local;
  int peer_port = -1, local_port = -1;
  if (!socket_endpoints(sock, &peer, &peer_port, &local, &local_port)) {
    ::close(sock);
    return false;
  }
  const char* refused = t_over_capacity ? "too many connections (max_connections)" : admit(peer);
  if (refused) {
    ++refused_;
    // On the accept thread or a fresh one: answered without waiting for reads.
    AccessEntry e;
    e.peer = peer;
    e.id = request_id("");
    e.status = 503;
    const std::string busy = refusal(503, refused, "", node_name_, e.id);
    e.bytes = answer_body_bytes(busy);
    (void)::send(sock, busy.data(), busy.size(), MSG_NOSIGNAL | MSG_DONTWAIT);
    ::shutdown(sock, SHUT_RDWR);
    ::close(sock);
    log(e);
    return false;
  }
  {
    // Gone (its buffers freed) before the socket closes, so nothing of the
    // connection is still held once its client has read the end.
    Connection c(*this, sock);
    c.serve(peer, peer_port, local, local_port);
  }
  release(peer);
  ::shutdown(sock, SHUT_RDWR);
  ::close(sock);
  return true;
}

}  // namespace isocast::server
