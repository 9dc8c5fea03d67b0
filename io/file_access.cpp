#include "io/file_access.h"

#include <dirent.h>
#include <fcntl.h>
#include <linux/openat2.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <utility>

#include "io/error.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

constexpr int kReadFlags = O_RDONLY | O_NONBLOCK | O_CLOEXEC | O_NOCTTY;

std::string fd_link(int fd) { return "/proc/self/fd/" + std::to_string(fd); }

bool have_proc_fd() {
  static const bool have = ::access("/proc/self/fd", X_OK) == 0;
  return have;
}

long openat2_call(int dirfd, const char* path, std::uint64_t flags) {
  open_how how{};
  how.flags = flags;
  how.resolve = RESOLVE_BENEATH | RESOLVE_NO_MAGICLINKS;
  long fd;
  do fd = ::syscall(SYS_openat2, dirfd, path, &how, sizeof how);
  while (fd < 0 && errno == EINTR);
  return fd;
}

int open_retrying(const char* path, int flags) {
  int fd;
  do fd = ::open(path, flags);
  while (fd < 0 && errno == EINTR);
  return fd;
}

// Closes fd on scope exit unless released.
struct FdCloser {
  int fd;
  ~FdCloser() {
    if (fd >= 0) ::close(fd);
  }
  int release() { return std::exchange(fd, -1); }
};

[[noreturn]] void fail(const fs::path& path, const std::string& what) { throw IoError(path.string(), what); }

// Thrown for a path that does not exist (open_input_if_exists returns nullopt).
struct Missing : IoError {
  explicit Missing(const fs::path& path) : IoError(path.string(), "no such file or folder") {}
};

[[noreturn]] void fail_errno(const fs::path& path, int err) {
  if (err == ENOENT || err == ENOTDIR) throw Missing(path);
  fail(path, std::string("cannot open: ") + std::strerror(err));
}

[[noreturn]] void outside(const fs::path& path) { fail(path, "lies outside the data folder (refused)"); }

// True when `target` (a canonical absolute path) is `root` or below it.
bool inside(const std::string& target, const std::string& root) {
  if (root == "/") return !target.empty() && target[0] == '/';
  return target == root || (target.size() > root.size() && target.compare(0, root.size(), root) == 0 &&
                            target[root.size()] == '/');
}

// The path to open relative to the root (lexically; the kernel, or the
// check of the opened descriptor, decides whether it stays inside).
fs::path relative_to(const fs::path& path, const InputRoot& root) {
  const fs::path abs = path.is_absolute() ? path : fs::absolute(path);
  fs::path rel = abs.lexically_relative(root.path());
  if (rel.empty()) rel = abs;  // no common base: the kernel refuses it
  return rel;
}

// The fallback: an O_PATH open (no side effects, never blocks) whose
// /proc/self/fd link must lie inside the root, then a re-open through it.
int open_checked(const fs::path& path, const InputRoot& root) {
  FdCloser probe{open_retrying(path.c_str(), O_PATH | O_CLOEXEC)};
  if (probe.fd < 0) fail_errno(path, errno);
  char buf[PATH_MAX + 1];
  const ssize_t n = ::readlink(fd_link(probe.fd).c_str(), buf, PATH_MAX);
  if (n <= 0) fail(path, std::string("cannot check where it leads: ") + std::strerror(errno));
  const std::string target(buf, static_cast<std::size_t>(n));
  if (!inside(target, root.path().string())) outside(path);
  struct stat st {};
  if (::fstat(probe.fd, &st) != 0) fail_errno(path, errno);
  // Refused here already: a FIFO or device is never opened for reading.
  if (!S_ISREG(st.st_mode) && !S_ISDIR(st.st_mode)) return probe.release();
  const int fd = open_retrying(fd_link(probe.fd).c_str(), kReadFlags);
  if (fd < 0) fail_errno(path, errno);
  return fd;
}

// Opens path beneath the root: openat2 when the kernel has it, the checked
// open when it does not or when openat2 refuses (EXDEV: outside, or an
// absolute symlink that may still lead inside).
int open_beneath(const fs::path& path, const InputRoot& root) {
  if (root.uses_openat2()) {
    const fs::path rel = relative_to(path, root);
    for (int attempt = 0; attempt < 3; ++attempt) {
      const long fd = openat2_call(root.fd(), rel.c_str(), kReadFlags);
      if (fd >= 0) return static_cast<int>(fd);
      if (errno == EAGAIN) continue;  // a concurrent rename; try again
      if (errno != EXDEV) fail_errno(path, errno);
      break;
    }
  }
  return open_checked(path, root);
}

std::string kind_of(mode_t mode) {
  if (S_ISFIFO(mode)) return "a FIFO (named pipe)";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  if (S_ISSOCK(mode)) return "a socket";
  if (S_ISLNK(mode)) return "a symbolic link";
  return "not a regular file";
}

void check_kind(const fs::path& path, const struct stat& st, InputKind kind) {
  const bool dir = S_ISDIR(st.st_mode), reg = S_ISREG(st.st_mode);
  if (!dir && !reg) fail(path, "is " + kind_of(st.st_mode) + ", not a regular file (refused)");
  if (dir && kind == InputKind::File) fail(path, "is a folder, not a file");
  if (reg && kind == InputKind::Folder) fail(path, "is not a folder");
}

std::optional<InputFile> open_impl(const fs::path& path, const InputRoot* root, InputKind kind,
                                   bool missing_ok) {
  FdCloser fd{-1};
  try {
    fd.fd = root ? open_beneath(path, *root) : open_retrying(path.c_str(), kReadFlags);
    if (fd.fd < 0) fail_errno(path, errno);
  } catch (const Missing&) {
    if (missing_ok) return std::nullopt;
    throw;
  }
  struct stat st {};
  if (::fstat(fd.fd, &st) != 0) fail_errno(path, errno);
  check_kind(path, st, kind);
  // Blocking reads from here on (O_NONBLOCK only kept open() from waiting).
  const int flags = ::fcntl(fd.fd, F_GETFL);
  if (flags >= 0) ::fcntl(fd.fd, F_SETFL, flags & ~O_NONBLOCK);
  return InputFile(fd.release(), st, path);
}

bool is_dot(const char* name) { return std::strcmp(name, ".") == 0 || std::strcmp(name, "..") == 0; }

// Folders nested deeper than this are not entered.
constexpr int kMaxFolderDepth = 64;

// One folder of list_input_files: `dirfd` is open on `folder` (and owned).
void list_folder(int dirfd, const fs::path& folder, const InputRoot* root, int depth, std::vector<fs::path>& out,
                 std::vector<std::string>* skipped) {
  DIR* dir = ::fdopendir(dirfd);
  if (!dir) {
    ::close(dirfd);
    fail(folder, std::string("cannot list folder: ") + std::strerror(errno));
  }
  struct Closer {
    DIR* d;
    ~Closer() { ::closedir(d); }
  } closer{dir};
  std::vector<std::pair<std::string, unsigned char>> entries;
  errno = 0;
  while (const dirent* e = ::readdir(dir)) {
    if (!is_dot(e->d_name)) entries.emplace_back(e->d_name, e->d_type);
    errno = 0;
  }
  if (errno != 0) fail(folder, std::string("cannot list folder: ") + std::strerror(errno));
  for (auto& [name, type] : entries) {
    const fs::path child = folder / name;
    if (type == DT_UNKNOWN) {
      struct stat st {};
      if (::fstatat(dirfd, name.c_str(), &st, AT_SYMLINK_NOFOLLOW) != 0) continue;  // gone meanwhile
      type = S_ISDIR(st.st_mode) ? DT_DIR : S_ISREG(st.st_mode) ? DT_REG : S_ISLNK(st.st_mode) ? DT_LNK : DT_FIFO;
    }
    if (type == DT_REG) {  // a file of this folder: inside, as the folder is
      out.push_back(child);
    } else if (type == DT_DIR) {
      if (depth >= kMaxFolderDepth) {
        if (skipped) skipped->push_back(child.string() + ": nested too deep (not entered)");
        continue;
      }
      // Below an open folder, never through a symlink: inside as well.
      const int sub = ::openat(dirfd, name.c_str(), O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC | O_NONBLOCK);
      if (sub < 0) {
        if (skipped) skipped->push_back(child.string() + ": cannot open folder: " + std::strerror(errno));
        continue;
      }
      list_folder(sub, child, root, depth + 1, out, skipped);
    } else if (type == DT_LNK) {
      // Followed to a file when it resolves inside (folders are not entered).
      try {
        if (!open_input(child, root, InputKind::FileOrFolder).is_folder()) out.push_back(child);
      } catch (const IoError& e) {
        if (skipped) skipped->push_back(e.what());
      }
    } else if (skipped) {
      struct stat st {};
      const bool known = ::fstatat(dirfd, name.c_str(), &st, AT_SYMLINK_NOFOLLOW) == 0;
      skipped->push_back(child.string() + ": is " + (known ? kind_of(st.st_mode) : "not a regular file") +
                         ", not a regular file (skipped)");
    }
  }
}

}  // namespace

// --- InputRoot --------------------------------------------------------------

InputRoot::InputRoot(const fs::path& folder) {
  std::error_code ec;
  path_ = fs::canonical(folder, ec);
  if (ec) throw IoError(folder.string(), "cannot open the folder: " + ec.message());
  fd_ = open_retrying(path_.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd_ < 0) throw IoError(folder.string(), std::string("cannot open the folder: ") + std::strerror(errno));
  if (!have_proc_fd()) {
    ::close(fd_);
    throw IoError(folder.string(), "confining reads to this folder needs /proc/self/fd (is /proc mounted?)");
  }
  // ISOCAST_CONFINE_WITHOUT_OPENAT2=1: the checked open only, as on a
  // kernel without openat2 (how the tests cover that path).
  const char* without = std::getenv("ISOCAST_CONFINE_WITHOUT_OPENAT2");
  if (without && std::strcmp(without, "1") == 0) return;
  const long probe = openat2_call(fd_, ".", O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  openat2_ = probe >= 0;
  if (probe >= 0) ::close(static_cast<int>(probe));
}

InputRoot::~InputRoot() {
  if (fd_ >= 0) ::close(fd_);
}

std::string InputRoot::relative_message(std::string message) const {
  const std::string root = path_.string();
  if (root.size() <= 1) return message;
  auto name_char = [](char c) { return c != ':' && c != ' ' && c != '"' && c != '\'' && c != ')' && c != ','; };
  for (std::size_t at = message.find(root); at != std::string::npos; at = message.find(root, at)) {
    const std::size_t end = at + root.size();
    if (end < message.size() && message[end] == '/') {
      message.erase(at, root.size() + 1);
    } else if (end == message.size() || !name_char(message[end])) {
      message.replace(at, root.size(), ".");
      ++at;
    } else {
      at = end;  // a longer name that merely starts like the root
    }
  }
  return message;
}

// --- InputFile --------------------------------------------------------------

InputFile::InputFile(int fd, const struct stat& st, fs::path path) : fd_(fd), st_(st), path_(std::move(path)) {}

InputFile::~InputFile() {
  if (fd_ >= 0) ::close(fd_);
}

InputFile::InputFile(InputFile&& o) noexcept
    : fd_(std::exchange(o.fd_, -1)), st_(o.st_), path_(std::move(o.path_)) {}

InputFile& InputFile::operator=(InputFile&& o) noexcept {
  if (this != &o) {
    if (fd_ >= 0) ::close(fd_);
    fd_ = std::exchange(o.fd_, -1);
    st_ = o.st_;
    path_ = std::move(o.path_);
  }
  return *this;
}

std::string InputFile::name_for_libraries() const {
  return have_proc_fd() ? fd_link(fd_) : path_.string();
}

FileIdentity identity_of(const struct stat& st) {
  return {static_cast<std::uint64_t>(st.st_dev), static_cast<std::uint64_t>(st.st_ino),
          static_cast<std::uint64_t>(st.st_size),
          static_cast<std::int64_t>(st.st_mtim.tv_sec) * 1000000000 + st.st_mtim.tv_nsec};
}

// --- Opening ----------------------------------------------------------------

InputFile open_input(const fs::path& path, const InputRoot* root, InputKind kind) {
  return *open_impl(path, root, kind, false);
}

std::optional<InputFile> open_input_if_exists(const fs::path& path, const InputRoot* root, InputKind kind) {
  return open_impl(path, root, kind, true);
}

std::vector<fs::path> list_input_files(const fs::path& folder, const InputRoot* root,
                                       std::vector<std::string>* skipped) {
  InputFile dir = open_input(folder, root, InputKind::Folder);
  const int fd = ::dup(dir.fd());
  if (fd < 0) fail(folder, std::string("cannot list folder: ") + std::strerror(errno));
  std::vector<fs::path> out;
  list_folder(fd, folder, root, 0, out, skipped);
  std::sort(out.begin(), out.end());
  return out;
}

}  // namespace isocast
