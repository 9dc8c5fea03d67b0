#include "tests/server_faults/fault_util.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <stdexcept>
#include <thread>

extern char** environ;

namespace isocast::faults {

using Clock = std::chrono::steady_clock;

std::unique_ptr<httplib::Client> make_client(int port, int read_timeout_s) {
  auto c = std::make_unique<httplib::Client>("127.0.0.1", port);
  c->set_connection_timeout(10, 0);
  c->set_read_timeout(read_timeout_s, 0);
  c->set_write_timeout(10, 0);
  return c;
}

httplib::Result post_json(httplib::Client& client, const std::string& path, const json& body,
                          const httplib::Headers& headers) {
  return client.Post(path.c_str(), headers, body.dump(), "application/json");
}

json metrics(int port) {
  auto c = make_client(port, 30);
  auto r = c->Get("/v1/metrics");
  if (!r || r->status != 200) return nullptr;
  return json::parse(r->body, nullptr, false);
}

std::int64_t counter(const json& m, const std::string& group, const std::string& key) {
  if (!m.is_object() || !m.contains(group) || !m[group].is_object() || !m[group].contains(key) ||
      !m[group][key].is_number())
    return -1;
  return m[group][key].get<std::int64_t>();
}

std::int64_t counter(const json& m, const std::string& key) {
  if (!m.is_object() || !m.contains(key) || !m[key].is_number()) return -1;
  return m[key].get<std::int64_t>();
}

server::Server* start_data_server(const fs::path& data,
                                  const std::function<void(server::ServerConfig&)>& tweak) {
  server::ServerConfig c;
  c.port = 0;
  c.access_log = "off";  // quiet output: a failure stays readable
  c.phantoms = false;
  c.data = data;
  c.render_threads = 1;
  if (tweak) tweak(c);
  auto server = std::make_unique<server::Server>(c);
  server->start();
  return server.release();
}

bool wait_until(const std::function<bool()>& done, double seconds) {
  const auto end = Clock::now() + std::chrono::duration<double>(seconds);
  while (!done()) {
    if (Clock::now() > end) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return true;
}

json wait_loaded(int port, const std::string& id, double seconds) {
  auto c = make_client(port, 30);
  json last;
  const bool ok = wait_until(
      [&] {
        auto r = c->Get(("/v1/volumes/" + id).c_str());
        if (!r) return false;
        last = json::parse(r->body, nullptr, false);
        const std::string s = last.value("status", "");
        return s != "loading" && s != "unloaded";
      },
      seconds);
  return ok ? last : json();
}

namespace {

int connect_loopback(int port, int* error) {
  const int s = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (s < 0) {
    *error = errno;
    return -1;
  }
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  if (::connect(s, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    *error = errno;
    ::close(s);
    return -1;
  }
  *error = 0;
  return s;
}

}  // namespace

int send_request(int port, const std::string& path, const std::string& body) {
  int error = 0;
  const int s = connect_loopback(port, &error);
  if (s < 0) return -1;
  const std::string msg = "POST " + path + " HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) +
                          "\r\nContent-Type: application/json\r\nContent-Length: " +
                          std::to_string(body.size()) + "\r\n\r\n" + body;
  std::size_t sent = 0;
  while (sent < msg.size()) {
    const ssize_t n = ::send(s, msg.data() + sent, msg.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) {
      ::close(s);
      return -1;
    }
    sent += static_cast<std::size_t>(n);
  }
  return s;
}

bool connection_refused(int port) {
  int error = 0;
  const int s = connect_loopback(port, &error);
  if (s >= 0) ::close(s);
  return s < 0 && error == ECONNREFUSED;
}

Snapshot snapshot(const fs::path& dir) {
  Snapshot out;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    FileState st;
    st.size = e.is_regular_file() ? e.file_size() : 0;
    st.mtime = fs::last_write_time(e.path());
    out[e.path().lexically_relative(dir).generic_string()] = st;
  }
  return out;
}

std::pair<int, int> png_size(const std::string& b) {
  static const char kSig[] = "\x89PNG\r\n\x1a\n";
  if (b.size() < 24 || b.compare(0, 8, kSig, 8) != 0 || b.compare(12, 4, "IHDR") != 0) return {-1, -1};
  auto be32 = [&](std::size_t at) {
    return static_cast<int>((static_cast<std::uint32_t>(static_cast<unsigned char>(b[at])) << 24) |
                            (static_cast<std::uint32_t>(static_cast<unsigned char>(b[at + 1])) << 16) |
                            (static_cast<std::uint32_t>(static_cast<unsigned char>(b[at + 2])) << 8) |
                            static_cast<std::uint32_t>(static_cast<unsigned char>(b[at + 3])));
  };
  return {be32(16), be32(20)};
}

// ---------------------------------------------------------------------------

Child::Child(const fs::path& exe, const std::vector<std::string>& args, const fs::path& cwd,
             const std::vector<std::string>& env) {
  int pipe_fds[2];
  if (::pipe2(pipe_fds, O_CLOEXEC) != 0) throw std::runtime_error("pipe2 failed");
  // The environment: ours, with `env` replacing entries of the same name.
  std::vector<std::string> entries(env);
  for (char** e = environ; *e; ++e) {
    const std::string s = *e;
    const std::string name = s.substr(0, s.find('='));
    bool replaced = false;
    for (const std::string& x : env) replaced |= x.substr(0, x.find('=')) == name;
    if (!replaced) entries.push_back(s);
  }
  std::vector<char*> envp, argv;
  for (std::string& s : entries) envp.push_back(s.data());
  envp.push_back(nullptr);
  std::string exe_s = exe.string();
  std::vector<std::string> args_copy(args);
  argv.push_back(exe_s.data());
  for (std::string& a : args_copy) argv.push_back(a.data());
  argv.push_back(nullptr);

  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_adddup2(&actions, pipe_fds[1], STDOUT_FILENO);
  posix_spawn_file_actions_addchdir_np(&actions, cwd.c_str());
  const int rc = ::posix_spawn(&pid_, exe_s.c_str(), &actions, nullptr, argv.data(), envp.data());
  posix_spawn_file_actions_destroy(&actions);
  ::close(pipe_fds[1]);
  if (rc != 0) {
    ::close(pipe_fds[0]);
    pid_ = -1;
    throw std::runtime_error("cannot start " + exe_s + ": " + std::strerror(rc));
  }
  out_ = pipe_fds[0];
}

Child::~Child() {
  if (pid_ > 0 && !reaped_) {
    ::kill(pid_, SIGKILL);
    int status = 0;
    ::waitpid(pid_, &status, 0);
  }
  if (out_ >= 0) ::close(out_);
}

bool Child::read_line(std::string* line, double seconds) {
  const auto end = Clock::now() + std::chrono::duration<double>(seconds);
  for (;;) {
    const auto nl = buffer_.find('\n');
    if (nl != std::string::npos) {
      *line = buffer_.substr(0, nl);
      buffer_.erase(0, nl + 1);
      return true;
    }
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(end - Clock::now()).count();
    if (left <= 0) return false;
    pollfd p{out_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left)) <= 0) continue;
    char buf[4096];
    const ssize_t n = ::read(out_, buf, sizeof buf);
    if (n <= 0) return false;
    buffer_.append(buf, static_cast<std::size_t>(n));
  }
}

void Child::signal(int sig) const {
  if (pid_ > 0 && !reaped_) ::kill(pid_, sig);
}

bool Child::wait_exit(double seconds, int* status) {
  if (reaped_) return true;
  const bool exited = wait_until(
      [&] {
        const pid_t r = ::waitpid(pid_, status, WNOHANG);
        return r == pid_;
      },
      seconds);
  reaped_ = exited;
  return exited;
}

}  // namespace isocast::faults
