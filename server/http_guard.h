// The HTTP front of the service: connections admitted, read and bounded
// before cpp-httplib's request handling sees them.
//
// cpp-httplib 0.11.4 (Debian 12) serves each connection on one thread of a
// fixed pool from its first byte to its last: 8 threads, so 8 clients that
// send one header line per second (or 50 idle keep-alive sockets) hold every
// thread and nobody else is served; it enforces its body limit only on
// Content-Length (a chunked body is read whole, a gzip body inflated).
//
// GuardedServer keeps httplib's parser, router and response writer and
// replaces how connections are served (it overrides the virtual
// process_and_close_socket, which httplib's accept loop calls per
// connection, and the task queue that runs it):
//
// - Each accepted connection gets a thread of its own, up to
//   max_connections in total and max_connections_per_client per peer
//   address; past either, the connection is answered 503 at once and
//   closed (on the accept thread once even the threads run out: a few more
//   than max_connections, for those still refusing or closing).
// - That thread reads a whole request into memory with poll() and
//   deadlines: the wait for a request's first byte (idle_timeout_s), the
//   request line and headers (header_timeout_s, at most max_header_bytes),
//   the body (body_timeout_s, at most max_body_bytes decoded: Content-Length
//   or chunked, decoded here). Content encodings are refused (415), two
//   different Content-Length headers or Content-Length with
//   Transfer-Encoding are 400, an unknown transfer coding 501, a late
//   request 408, a large one 413 or 431.
// - Only then does it take one of `workers` slots (http_threads) and hand
//   httplib's process_request a Stream over the rebuilt request (decoded
//   body, Content-Length) that reports the real peer and local address.
//   The handler runs on the connection's thread, so connection_socket()
//   gives it its own socket (to notice a client that hung up, with
//   peer_closed of server/connection.h). The answer is buffered, the slot
//   released, then written within write_timeout_s. A slow client holds a
//   thread, never a worker.
// - Paths given to set_priority_path (health checks) skip the slots: they
//   are answered even when every worker is busy.
// - A request whose path carries a volume id (/v1/volumes/{vid}/renders,
//   ...) is routed as the unprefixed route (server/route_alias.h).
// - Every answer, refusals included, carries X-Isocast-Node (set_node_name)
//   and X-Request-Id (the client's own when sane, else a new one; one line
//   of the access log per answer, server/access_log.h).
#pragma once

#include <httplib.h>

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <map>
#include <mutex>
#include <set>
#include <string>

namespace isocast::server {

class AccessLog;
struct AccessEntry;

struct GuardLimits {
  std::int64_t max_body_bytes = 1ll << 20;  // decoded bytes
  std::size_t max_header_bytes = 64 * 1024;  // request line and headers
  double header_timeout_s = 10;  // first byte of a request to the end of its headers
  double body_timeout_s = 30;    // end of the headers to the end of the body
  double idle_timeout_s = 5;     // a kept-alive connection waits this long for a request
  double write_timeout_s = 30;   // to write one answer
  int max_connections = 128;
  int max_connections_per_client = 16;
  int workers = 8;  // requests handled at once
};

struct GuardCounters {
  std::int64_t connections_open = 0, connections_total = 0, connections_refused = 0;
  std::int64_t connection_threads = 0;  // connection threads not yet ended (of every server in the process)
  std::int64_t timeouts = 0;   // 408: headers or body too slow
  std::int64_t refusals = 0;   // 400/413/415/431/501 answered here
  int workers_busy = 0;
};

class GuardedServer : public httplib::Server {
 public:
  explicit GuardedServer(GuardLimits limits);
  ~GuardedServer() override;
  // After bind_to_port: httplib listens with a backlog of 5, so a burst of
  // connections waits for SYN retransmits (1 s, 3 s); widened to SOMAXCONN.
  void widen_backlog();
  // Requests for this path (without query) do not wait for a worker.
  void set_priority_path(const std::string& path);
  // Sent as X-Isocast-Node on every answer (before listening; "" sends none).
  void set_node_name(const std::string& name);
  // Every answer is logged there (before listening; null: none). Not owned.
  void set_access_log(AccessLog* log);
  GuardCounters counters() const;
  // The socket of the request this thread is handling (-1 outside a
  // handler): open, and owned by this thread, until the handler returns.
  static int connection_socket();
  const GuardLimits& limits() const { return limits_; }

 private:
  class Connection;
  class ConnectionThreads;
  friend class Connection;
  friend class ConnectionThreads;

  bool process_and_close_socket(socket_t sock) override;
  // Admission of a connection from `peer`: nullptr, or why not (nothing
  // counted) when the total or the peer's cap is reached.
  const char* admit(const std::string& peer);
  void release(const std::string& peer);
  void acquire_worker();
  void release_worker();
  bool stopped() const { return svr_sock_ == INVALID_SOCKET; }
  // httplib's request handling over one rebuilt request.
  bool handle(httplib::Stream& stream, bool close_connection, bool& connection_closed);

  const GuardLimits limits_;
  std::set<std::string> priority_paths_;
  std::string node_name_;
  AccessLog* access_log_ = nullptr;
  void log(const AccessEntry& e);

  mutable std::mutex mutex_;
  std::condition_variable worker_cv_;
  std::map<std::string, int> per_client_;
  int open_ = 0, busy_ = 0;
  std::atomic<std::int64_t> total_{0}, refused_{0}, timeouts_{0}, refusals_{0};
};

}  // namespace isocast::server
