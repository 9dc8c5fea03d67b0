// Noticing that an HTTP client went away while its request waits, and the
// addresses of a connection. The handler's socket comes from
// GuardedServer::connection_socket() (server/http_guard.h): it runs on the
// connection's own thread, which owns the socket until the handler returns.
// (cpp-httplib 0.11.4 gives a handler neither the socket nor
// Request::is_connection_closed; before server/http_guard.h the socket was
// found by scanning /proc/self/fd, a race on other threads' descriptors.)
#pragma once

#include <string>

namespace isocast::server {

// The numeric address and port of both ends of a connected socket (IPv4 or
// IPv6); false when either is unknown.
bool socket_endpoints(int fd, std::string* peer_host, int* peer_port, std::string* local_host, int* local_port);

// True when the peer has closed or reset the connection (end of stream,
// POLLRDHUP/POLLHUP/POLLERR); false while it is open, even with unread
// pipelined bytes waiting. Does not block.
bool peer_closed(int fd);

}  // namespace isocast::server
