// io/load_identity.h: the loaders name every file they read (a NIfTI pair,
// a detached NRRD's data file), and a recorded identity tells how a file
// changed (issue 18).
#include <gtest/gtest.h>
#include <fcntl.h>
#include <sys/stat.h>

#include <fstream>
#include <sstream>

#include "io/load.h"
#include "io/load_identity.h"
#include "tests/common/testing.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

Volume ramp(std::int16_t offset) {
  std::vector<std::int16_t> v(8 * 8 * 8);
  for (std::size_t i = 0; i < v.size(); ++i) v[i] = static_cast<std::int16_t>(i % 97 + offset);
  return Volume::from_int16({8, 8, 8}, std::move(v));
}

std::string read_all(const fs::path& p) {
  std::ostringstream s;
  s << std::ifstream(p, std::ios::binary).rdbuf();
  return s.str();
}

std::vector<fs::path> paths_read(const fs::path& source) {
  ReadLog log;
  LoadOptions options;
  options.read_log = &log;
  load_volume(source, options);
  std::vector<fs::path> out;
  for (const FileStamp& f : log.files()) {
    EXPECT_TRUE(f.exists) << f.path;
    EXPECT_NE(f.header_hash, 0u) << f.path;
    out.push_back(f.path.filename());
  }
  return out;
}

TEST(LoadIdentity, LoadersNameEveryFileTheyRead) {
  const fs::path dir = testing::scratch_dir("load_identity_read");
  save_volume(ramp(0), dir / "one.nii.gz");
  EXPECT_EQ(paths_read(dir / "one.nii.gz"), std::vector<fs::path>{"one.nii.gz"});
  // A .hdr/.img pair: both, whichever is named.
  save_volume(ramp(0), dir / "plain.nii");
  const std::string bytes = read_all(dir / "plain.nii");
  std::string hdr = bytes.substr(0, 348);
  hdr.replace(344, 4, std::string("ni1\0", 4));
  hdr.replace(108, 4, std::string(4, '\0'));
  std::ofstream(dir / "pair.hdr", std::ios::binary) << hdr;
  std::ofstream(dir / "pair.img", std::ios::binary) << bytes.substr(352);
  const std::vector<fs::path> pair{"pair.hdr", "pair.img"};
  EXPECT_EQ(paths_read(dir / "pair.hdr"), pair);
  EXPECT_EQ(paths_read(dir / "pair.img"), pair);
  // A detached NRRD: the header and its data file.
  std::ofstream(dir / "d.nhdr") << "NRRD0004\ntype: short\ndimension: 3\nsizes: 8 8 8\nendian: little\n"
                                   "encoding: raw\ndata file: d.raw\n";
  std::ofstream(dir / "d.raw", std::ios::binary) << bytes.substr(352);
  EXPECT_EQ(paths_read(dir / "d.nhdr"), (std::vector<fs::path>{"d.nhdr", "d.raw"}));
}

TEST(LoadIdentity, TellsHowAFileChanged) {
  const fs::path dir = testing::scratch_dir("load_identity_changes");
  const fs::path file = dir / "v.nii";
  save_volume(ramp(0), file);
  const SourceIdentity id = identify(file);
  ASSERT_EQ(id.files.size(), 1u);
  EXPECT_TRUE(find_changes(id, true).empty());
  EXPECT_EQ(identify(file).digest(), id.digest());
  // Rewritten in place, same size, mtime set back: only ctime and bytes.
  struct stat before {};
  ASSERT_EQ(::stat(file.c_str(), &before), 0);
  save_volume(ramp(3), dir / "other.nii");
  const std::string other = read_all(dir / "other.nii");
  ASSERT_EQ(other.size(), static_cast<std::size_t>(before.st_size));
  std::ofstream(file, std::ios::binary | std::ios::in | std::ios::out).write(other.data(), static_cast<std::streamsize>(other.size()));
  const timespec times[2] = {{0, UTIME_OMIT}, before.st_mtim};
  ASSERT_EQ(::utimensat(AT_FDCWD, file.c_str(), times, 0), 0);
  auto changes = find_changes(id, false);
  ASSERT_EQ(changes.size(), 1u);
  EXPECT_EQ(changes[0].what, "ctime (written or replaced)");
  changes = find_changes(id, true);
  ASSERT_EQ(changes.size(), 1u);
  EXPECT_EQ(changes[0].what, "ctime (written or replaced), header bytes");
  EXPECT_NE(identify(file).digest(), id.digest());
  EXPECT_EQ(describe_changes(changes, dir), "v.nii: ctime (written or replaced), header bytes");
  // Renamed over: a new inode; removed: missing.
  const SourceIdentity id2 = identify(file);
  fs::rename(dir / "other.nii", file);
  changes = find_changes(id2, false);
  ASSERT_EQ(changes.size(), 1u);
  EXPECT_NE(changes[0].what.find("inode"), std::string::npos) << changes[0].what;
  fs::remove(file);
  changes = find_changes(id2, false);
  ASSERT_EQ(changes.size(), 1u);
  EXPECT_EQ(changes[0].what, "missing");
}

TEST(LoadIdentity, AFolderTellsAddedAndRemovedFiles) {
  const fs::path dir = testing::scratch_dir("load_identity_folder");
  fs::create_directories(dir / "s" / "sub");
  for (const char* n : {"a", "b", "sub/c"}) std::ofstream(dir / "s" / n) << n;
  const SourceIdentity id = identify(dir / "s");
  EXPECT_TRUE(id.folder);
  EXPECT_EQ(id.entries, (std::vector<std::string>{"a", "b", "sub/c"}));
  EXPECT_TRUE(find_changes(id).empty());
  fs::remove(dir / "s" / "b");
  std::ofstream(dir / "s" / "sub" / "d") << "d";
  const auto changes = find_changes(id);
  ASSERT_EQ(changes.size(), 2u);
  EXPECT_EQ(describe_changes(changes, dir / "s"), "b: removed; sub/d: added");
}

}  // namespace
}  // namespace isocast
