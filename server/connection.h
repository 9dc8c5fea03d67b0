// Noticing that an HTTP client went away while its request waits.
//
// cpp-httplib 0.11.4 (Debian 12) gives a handler neither the socket nor a
// "connection closed" query (Request::is_connection_closed came later), and
// calls set_socket_options only for the listening socket. So the handler
// finds its connection's socket among the process's open descriptors by
// the (peer address, peer port, local port) the Request carries, and polls
// it: the socket stays open (owned by the HTTP thread running the handler)
// until the handler returns, so the descriptor cannot be reused meanwhile.
#pragma once

#include <string>

namespace isocast::server {

// The numeric address and port of both ends of a connected socket (IPv4 or
// IPv6); false when either is unknown.
bool socket_endpoints(int fd, std::string* peer_host, int* peer_port, std::string* local_host, int* local_port);

// The descriptor of the TCP socket connected from remote_addr:remote_port
// to local_port, or -1 when none is found (Linux: /proc/self/fd).
int connection_fd(const std::string& remote_addr, int remote_port, int local_port);

// True when the peer has closed or reset the connection (end of stream,
// POLLRDHUP/POLLHUP/POLLERR); false while it is open, even with unread
// pipelined bytes waiting. Does not block.
bool peer_closed(int fd);

}  // namespace isocast::server
