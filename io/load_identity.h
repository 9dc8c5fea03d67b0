// What a load read, recorded so that a later change of the source is told
// apart from the data loaded from it (patient safety: a file replaced by
// the next patient's must never be shown under the first one's name).
//
// A file is stamped with stat(2) (device, inode, size, modification and
// status-change times in nanoseconds) and a hash of its first
// kHeaderBytes bytes. Any write to a file changes its ctime, which no
// utimensat can set back, and a file replaced by another (copy to a new
// name, rename over) has another inode: so a stat tells a change even when
// the size and the mtime were kept. The header hash is the same check by
// content, for filesystems whose inodes or times are coarse.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

namespace isocast {

constexpr std::size_t kHeaderBytes = 16384;

// One file as it was when stamped.
struct FileStamp {
  std::filesystem::path path;
  bool exists = false;
  std::uint64_t device = 0, inode = 0;
  std::int64_t size = 0, mtime_ns = 0, ctime_ns = 0;
  std::uint64_t header_hash = 0;  // FNV-1a 64 of the first kHeaderBytes bytes (0: not hashed)
  bool operator==(const FileStamp&) const = default;
};

// stat(2) of path (following symlinks), and its header hash when asked.
FileStamp stamp_file(const std::filesystem::path& path, bool hash_header = true);

// The files a loader opened, each stamped the first time it is named, just
// before it is read (so a change while it is read shows as a difference
// from the stamp). Thread-safe: the DICOM scan reads in parallel.
class ReadLog {
 public:
  void opened(const std::filesystem::path& path);
  std::vector<FileStamp> files() const;  // sorted by path

 private:
  mutable std::mutex mutex_;
  std::map<std::string, FileStamp> files_;
};

// The identity of a file or folder source: stamps of its files and, for a
// folder, the list of regular files beneath it (so an added or removed
// file is a change too). A path may be stamped more than once (when the
// source was named and again when the loader read it): every stamp must
// still hold for the source to be unchanged.
struct SourceIdentity {
  std::filesystem::path source;
  bool folder = false;
  std::vector<std::string> entries;  // folder: regular files beneath, relative, sorted
  std::vector<FileStamp> files;

  void add(const std::vector<FileStamp>& stamps);
  // A hash of everything above, for ids and cache keys.
  std::uint64_t digest() const;
};

// Stamps a source now: a file (and `also`), or every regular file beneath a
// folder (and `also`).
SourceIdentity identify(const std::filesystem::path& source, const std::vector<std::filesystem::path>& also = {});

// One difference between a recorded identity and the files now.
struct SourceChange {
  std::filesystem::path file;
  std::string what;  // "missing", "added", "size 10 -> 12 bytes, inode 3 -> 4, mtime, ctime", ...
};

// The differences (at most `limit`), empty when the source is unchanged.
// Stats only (and a re-listing of a folder); with rehash the header bytes
// are hashed again too.
std::vector<SourceChange> find_changes(const SourceIdentity& recorded, bool rehash = false, std::size_t limit = 8);

// "slice3.dcm: size 10 -> 12 bytes, ctime; and 2 more files", files named
// relative to `shown_from` when beneath it.
std::string describe_changes(const std::vector<SourceChange>& changes, const std::filesystem::path& shown_from);

}  // namespace isocast
