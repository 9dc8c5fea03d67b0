// Opening input files: every loader opens what it reads through here.
//
// - Never blocks: files are opened O_NONBLOCK (cleared afterwards), so a
//   FIFO cannot hang a load, and only regular files (and folders, where a
//   loader scans one) are accepted; FIFOs, devices and sockets are refused
//   with an error naming the file.
// - Confinement: with an InputRoot (the service's data folder) a file is
//   opened only when it resolves inside the root, symlinks and ".."
//   included: openat2(RESOLVE_BENEATH | RESOLVE_NO_MAGICLINKS) beneath the
//   root's descriptor, else (no openat2, or an absolute symlink, which
//   RESOLVE_BENEATH refuses even when it stays inside) an O_PATH open whose
//   /proc/self/fd link must lie inside the root, re-opened through that
//   link. Symlinks inside the root that stay inside are followed. A hard
//   link inside the root is inside by definition: it is a name of the file
//   in the root's tree, however else the file is named.
// - One file, one inode: a loader keeps the descriptor for as long as it
//   reads the file, and hands libraries that open by name (DCMTK, zlib,
//   std::ifstream) name_for_libraries(), "/proc/self/fd/N", which opens the
//   same inode; a file replaced during the load cannot swap in another file.
#pragma once

#include <sys/stat.h>

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

namespace isocast {

// A folder every input must resolve inside. Holds a descriptor of the
// folder for the lifetime of the object.
class InputRoot {
 public:
  // Throws IoError when `folder` is not a folder that can be opened, or
  // when /proc/self/fd (needed to check and re-open descriptors) is absent.
  explicit InputRoot(const std::filesystem::path& folder);
  ~InputRoot();
  InputRoot(const InputRoot&) = delete;
  InputRoot& operator=(const InputRoot&) = delete;

  // The folder's canonical path.
  const std::filesystem::path& path() const { return path_; }
  int fd() const { return fd_; }
  // True when the kernel's openat2 is used (else every open is checked
  // through /proc/self/fd).
  bool uses_openat2() const { return openat2_; }
  // `message` with the root's path taken out: "ROOT/a/b" becomes "a/b",
  // and "ROOT" alone ".", so errors name files relative to the root.
  std::string relative_message(std::string message) const;

 private:
  std::filesystem::path path_;
  int fd_ = -1;
  bool openat2_ = false;
};

// What a caller accepts.
enum class InputKind { File, Folder, FileOrFolder };

// An open input: an owned, read-only descriptor and its fstat.
class InputFile {
 public:
  InputFile() = default;
  InputFile(int fd, const struct stat& st, std::filesystem::path path);
  ~InputFile();
  InputFile(InputFile&& other) noexcept;
  InputFile& operator=(InputFile&& other) noexcept;
  InputFile(const InputFile&) = delete;
  InputFile& operator=(const InputFile&) = delete;

  int fd() const { return fd_; }
  const struct stat& stat() const { return st_; }
  bool is_folder() const { return S_ISDIR(st_.st_mode); }
  std::uint64_t size() const { return static_cast<std::uint64_t>(st_.st_size); }
  // The name the file was asked for (for messages).
  const std::filesystem::path& path() const { return path_; }
  // A name that opens this same file: "/proc/self/fd/N" (the path itself
  // only where /proc is not mounted, which InputRoot refuses).
  std::string name_for_libraries() const;

 private:
  int fd_ = -1;
  struct stat st_ {};
  std::filesystem::path path_;
};

// The identity of an opened file: device, inode, size and modification
// time. Two opens with equal identities read the same, unchanged file.
struct FileIdentity {
  std::uint64_t dev = 0, ino = 0, size = 0;
  std::int64_t mtime_ns = 0;
  bool operator==(const FileIdentity&) const = default;
};
FileIdentity identity_of(const struct stat& st);

// Opens `path` for reading. With a root, `path` (absolute, or relative to
// the root) must resolve inside the root. Throws IoError naming `path`:
// "no such file or folder", "lies outside the data folder (refused)", "is
// a FIFO (named pipe), not a regular file (refused)", ...
InputFile open_input(const std::filesystem::path& path, const InputRoot* root,
                     InputKind kind = InputKind::File);
// The same, but nullopt when `path` does not exist.
std::optional<InputFile> open_input_if_exists(const std::filesystem::path& path, const InputRoot* root,
                                              InputKind kind = InputKind::File);

// The regular files under `folder`, recursively and sorted, each opened
// (and closed again) through open_input to check it. Folders reached
// through symlinks are not entered. Entries that lead outside the root, or
// are not regular files or folders (FIFOs, devices, sockets), are left
// out; `skipped` (when given) gets one line per entry left out, naming it
// and why. Throws IoError when `folder` itself cannot be opened or listed.
std::vector<std::filesystem::path> list_input_files(const std::filesystem::path& folder,
                                                    const InputRoot* root,
                                                    std::vector<std::string>* skipped = nullptr);

}  // namespace isocast
