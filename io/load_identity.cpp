#include "io/load_identity.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <iterator>
#include <tuple>

namespace isocast {
namespace {

namespace fs = std::filesystem;

std::uint64_t fnv1a(const void* data, std::size_t size, std::uint64_t h = 1469598103934665603ull) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (std::size_t i = 0; i < size; ++i) h = (h ^ p[i]) * 1099511628211ull;
  return h;
}

template <class T>
std::uint64_t mix(std::uint64_t h, const T& v) {
  return fnv1a(&v, sizeof v, h);
}

std::uint64_t mix(std::uint64_t h, const std::string& s) {
  h = mix(h, s.size());
  return fnv1a(s.data(), s.size(), h);
}

std::int64_t ns(const timespec& t) { return static_cast<std::int64_t>(t.tv_sec) * 1000000000 + t.tv_nsec; }

// Regular files beneath dir (recursive, symlinks to files included), relative, sorted.
std::vector<std::string> list_entries(const fs::path& dir) {
  std::vector<std::string> out;
  std::error_code ec;
  for (fs::recursive_directory_iterator it(dir, fs::directory_options::skip_permission_denied, ec), end;
       !ec && it != end; it.increment(ec)) {
    std::error_code fe;
    if (!it->is_regular_file(fe)) continue;
    // Relative by its prefix: lexically_relative per entry is slow on a large series.
    const std::string& full = it->path().native();
    const std::size_t skip = dir.native().size() + (dir.native().ends_with('/') ? 0 : 1);
    out.push_back(full.size() > skip ? full.substr(skip) : it->path().lexically_relative(dir).generic_string());
  }
  std::sort(out.begin(), out.end());
  return out;
}

std::string shown(const fs::path& file, const fs::path& from) {
  if (from.empty()) return file.generic_string();
  const fs::path rel = file.lexically_relative(from);
  if (rel.empty() || *rel.begin() == "..") return file.filename().generic_string();
  return rel == "." ? file.filename().generic_string() : rel.generic_string();
}

// What differs between a recorded stamp and the file now ("" when nothing).
std::string difference(const FileStamp& was, const FileStamp& now) {
  if (was.exists && !now.exists) return "missing";
  if (!was.exists && now.exists) return "appeared";
  std::vector<std::string> what;
  if (was.size != now.size)
    what.push_back("size " + std::to_string(was.size) + " -> " + std::to_string(now.size) + " bytes");
  if (was.device != now.device || was.inode != now.inode)
    what.push_back("inode " + std::to_string(was.inode) + " -> " + std::to_string(now.inode) + " (replaced)");
  if (was.mtime_ns != now.mtime_ns) what.push_back("mtime");
  if (was.ctime_ns != now.ctime_ns) what.push_back("ctime (written or replaced)");
  if (was.header_hash != 0 && now.header_hash != 0 && was.header_hash != now.header_hash)
    what.push_back("header bytes");
  std::string s;
  for (const std::string& w : what) s += (s.empty() ? "" : ", ") + w;
  return s;
}

}  // namespace

FileStamp stamp_file(const fs::path& path, bool hash_header) {
  FileStamp s;
  s.path = path;
  // Only to hash the header: the stat alone is one system call.
  const int fd = hash_header ? ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NOCTTY | O_NONBLOCK) : -1;
  struct stat st {};
  if (fd < 0) {
    // Not readable (or gone): the stat alone, when there is one.
    if (::stat(path.c_str(), &st) != 0) return s;
  } else if (::fstat(fd, &st) != 0) {
    ::close(fd);
    return s;
  }
  s.exists = true;
  s.device = static_cast<std::uint64_t>(st.st_dev);
  s.inode = static_cast<std::uint64_t>(st.st_ino);
  s.size = static_cast<std::int64_t>(st.st_size);
  s.mtime_ns = ns(st.st_mtim);
  s.ctime_ns = ns(st.st_ctim);
  if (fd >= 0 && hash_header && S_ISREG(st.st_mode)) {
    std::vector<unsigned char> buf(kHeaderBytes);
    std::size_t got = 0;
    while (got < buf.size()) {
      const ssize_t n = ::read(fd, buf.data() + got, buf.size() - got);
      if (n <= 0) break;
      got += static_cast<std::size_t>(n);
    }
    s.header_hash = fnv1a(buf.data(), got) | 1;  // never 0 ("not hashed")
  }
  if (fd >= 0) ::close(fd);
  return s;
}

void ReadLog::opened(const fs::path& path) {
  const std::string key = path.string();
  {
    std::lock_guard lock(mutex_);
    if (files_.count(key)) return;
  }
  FileStamp s = stamp_file(path);
  std::lock_guard lock(mutex_);
  files_.emplace(key, std::move(s));  // a concurrent first stamp wins: both precede the reads
}

std::vector<FileStamp> ReadLog::files() const {
  std::lock_guard lock(mutex_);
  std::vector<FileStamp> out;
  for (const auto& [path, stamp] : files_) out.push_back(stamp);
  return out;
}

void SourceIdentity::add(const std::vector<FileStamp>& stamps) {
  // Sorted by path, then stamp, with equal stamps once: n log n, as checks
  // of a large series run before every render.
  files.insert(files.end(), stamps.begin(), stamps.end());
  auto key = [](const FileStamp& f) {
    return std::tie(f.path.native(), f.exists, f.device, f.inode, f.size, f.mtime_ns, f.ctime_ns, f.header_hash);
  };
  std::sort(files.begin(), files.end(), [&](const FileStamp& a, const FileStamp& b) { return key(a) < key(b); });
  files.erase(std::unique(files.begin(), files.end()), files.end());
}

std::uint64_t SourceIdentity::digest() const {
  std::uint64_t h = mix(1469598103934665603ull, std::string(folder ? "folder" : "file"));
  for (const std::string& e : entries) h = mix(h, e);
  for (const FileStamp& f : files) {
    h = mix(h, f.path.lexically_relative(folder ? source : source.parent_path()).generic_string());
    h = mix(h, f.exists);
    h = mix(h, f.device);
    h = mix(h, f.inode);
    h = mix(h, f.size);
    h = mix(h, f.mtime_ns);
    h = mix(h, f.ctime_ns);
    h = mix(h, f.header_hash);
  }
  return h;
}

SourceIdentity identify(const fs::path& source, const std::vector<fs::path>& also) {
  SourceIdentity id;
  id.source = source;
  std::error_code ec;
  id.folder = fs::is_directory(source, ec);
  std::vector<FileStamp> stamps;
  if (id.folder) {
    id.entries = list_entries(source);
    for (const std::string& e : id.entries) stamps.push_back(stamp_file(source / e));
  } else {
    stamps.push_back(stamp_file(source));
  }
  for (const fs::path& p : also)
    if (std::none_of(stamps.begin(), stamps.end(), [&](const FileStamp& s) { return s.path == p; }))
      stamps.push_back(stamp_file(p));
  id.add(stamps);
  return id;
}

std::vector<SourceChange> find_changes(const SourceIdentity& recorded, bool rehash, std::size_t limit) {
  std::vector<SourceChange> out;
  if (recorded.folder) {
    const std::vector<std::string> now = list_entries(recorded.source);
    if (now != recorded.entries) {
      std::vector<std::string> removed, added;  // both lists are sorted
      std::set_difference(recorded.entries.begin(), recorded.entries.end(), now.begin(), now.end(),
                          std::back_inserter(removed));
      std::set_difference(now.begin(), now.end(), recorded.entries.begin(), recorded.entries.end(),
                          std::back_inserter(added));
      for (const std::string& e : removed)
        if (out.size() < limit) out.push_back({recorded.source / e, "removed"});
      for (const std::string& e : added)
        if (out.size() < limit) out.push_back({recorded.source / e, "added"});
    }
  }
  for (const FileStamp& f : recorded.files) {
    if (out.size() >= limit) break;
    if (std::any_of(out.begin(), out.end(), [&](const SourceChange& c) { return c.file == f.path; })) continue;
    const std::string d = difference(f, stamp_file(f.path, rehash && f.header_hash != 0));
    if (!d.empty()) out.push_back({f.path, d});
  }
  return out;
}

std::string describe_changes(const std::vector<SourceChange>& changes, const fs::path& shown_from) {
  std::string s;
  constexpr std::size_t kShown = 3;
  for (std::size_t i = 0; i < changes.size() && i < kShown; ++i)
    s += (i ? "; " : "") + shown(changes[i].file, shown_from) + ": " + changes[i].what;
  if (changes.size() > kShown) s += "; and " + std::to_string(changes.size() - kShown) + " more";
  return s;
}

}  // namespace isocast
