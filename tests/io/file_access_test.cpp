// io/file_access.h and the loaders that use it: what open_input accepts
// (regular files; FIFOs and devices refused without blocking) and, under an
// InputRoot, only what resolves inside it (symlinks, "..", absolute names,
// hard links, magic links); folder listings; and files replaced while a
// load runs: a load reads the file it opened (or, for DICOM, refuses a
// file that changed between header and pixels), never a mixture and never
// a file outside.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <functional>
#include <future>

#include "io/error.h"
#include "io/file_access.h"
#include "io/load.h"
#include "samples/dicom_writer.h"
#include "tests/common/testing.h"
#include "tests/io/io_test_util.h"

namespace isocast::iotest {
namespace {

using Clock = std::chrono::steady_clock;

// The IoError message of f(); "" when it does not throw one.
std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const IoError& e) {
    return e.what();
  }
  return "";
}

bool has(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

// Runs `what` on the first progress report whose stage contains `stage`.
class OnStage : public Progress {
 public:
  OnStage(std::string stage, std::function<void()> what) : stage_(std::move(stage)), what_(std::move(what)) {}
  void update(double, std::string_view stage) override {
    if (!done_ && stage.find(stage_) != std::string_view::npos) {
      done_ = true;
      what_();
    }
  }
  bool done() const { return done_; }

 private:
  std::string stage_;
  std::function<void()> what_;
  bool done_ = false;
};

// A folder "data" (the root) beside a folder "outside".
struct Tree {
  fs::path top, data, outside;
  explicit Tree(const std::string& name)
      : top(testing::scratch_dir(name)), data(top / "data"), outside(top / "outside") {
    fs::create_directories(data);
    fs::create_directories(outside);
  }
};

TEST(OpenInput, RegularFilesOnlyAndNeverBlocking) {
  const Tree t("file_access_kinds");
  write_file(t.data / "a.bin", "abc");
  const InputFile f = open_input(t.data / "a.bin", nullptr);
  EXPECT_EQ(f.size(), 3u);
  EXPECT_EQ(read_file(f.name_for_libraries()), "abc");
  // A FIFO with no writer: refused at once (a blocking open would wait for ever).
  ASSERT_EQ(::mkfifo((t.data / "pipe").c_str(), 0600), 0);
  const auto t0 = Clock::now();
  const std::string fifo = error_of([&] { open_input(t.data / "pipe", nullptr); });
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - t0).count(), 1.0);
  EXPECT_TRUE(has(fifo, "pipe") && has(fifo, "FIFO")) << fifo;
  EXPECT_TRUE(has(error_of([] { open_input("/dev/null", nullptr); }), "character device"));
  EXPECT_TRUE(has(error_of([&] { open_input(t.data, nullptr); }), "is a folder"));
  EXPECT_TRUE(has(error_of([&] { open_input(t.data / "a.bin", nullptr, InputKind::Folder); }), "not a folder"));
  EXPECT_TRUE(has(error_of([&] { open_input(t.data / "gone", nullptr); }), "no such file"));
  EXPECT_FALSE(open_input_if_exists(t.data / "gone", nullptr));
  EXPECT_TRUE(open_input(t.data, nullptr, InputKind::FileOrFolder).is_folder());
}

// Runs `body` twice: with openat2 (where the kernel has it) and with the
// checked open of the fallback (ISOCAST_CONFINE_WITHOUT_OPENAT2).
void in_both_modes(const std::function<void(bool fallback)>& body) {
  for (const bool fallback : {false, true}) {
    SCOPED_TRACE(fallback ? "checked open (no openat2)" : "openat2 where available");
    if (fallback) ::setenv("ISOCAST_CONFINE_WITHOUT_OPENAT2", "1", 1);
    body(fallback);
    ::unsetenv("ISOCAST_CONFINE_WITHOUT_OPENAT2");
  }
}

TEST(OpenInput, UnderARootOnlyWhatResolvesInside) {
  in_both_modes([](bool fallback) {
    const Tree t(fallback ? "file_access_root_fallback" : "file_access_root");
    write_file(t.data / "in.bin", "inside");
    write_file(t.outside / "out.bin", "outside");
    fs::create_directories(t.data / "sub");
    fs::create_symlink("../in.bin", t.data / "sub" / "rel-in");           // relative, stays inside
    fs::create_symlink(t.data / "in.bin", t.data / "abs-in");              // absolute, stays inside
    fs::create_symlink(t.outside / "out.bin", t.data / "abs-out");         // leads out
    fs::create_symlink("../outside/out.bin", t.data / "rel-out");          // leads out by ".."
    fs::create_symlink("/proc/self/root" + (t.outside / "out.bin").string(), t.data / "magic");
    fs::create_hard_link(t.outside / "out.bin", t.data / "hard.bin");      // a name inside
    const InputRoot root(t.data);
    EXPECT_TRUE(!fallback || !root.uses_openat2());
    const std::string in = read_file(open_input(t.data / "in.bin", &root).name_for_libraries());
    EXPECT_EQ(in, "inside");
    EXPECT_EQ(read_file(open_input(t.data / "sub" / "rel-in", &root).name_for_libraries()), "inside");
    EXPECT_EQ(read_file(open_input(t.data / "abs-in", &root).name_for_libraries()), "inside");
    EXPECT_EQ(read_file(open_input(t.data / "hard.bin", &root).name_for_libraries()), "outside");
    for (const fs::path& p : {t.data / "abs-out", t.data / "rel-out", t.data / "magic", t.outside / "out.bin",
                              t.data / ".." / "outside" / "out.bin",
                              t.data / "sub" / ".." / ".." / "outside" / "out.bin"}) {
      const std::string e = error_of([&] { open_input(p, &root); });
      EXPECT_TRUE(has(e, "outside the data folder")) << p << ": " << e;
    }
    // Relative names are taken relative to the working folder, like any path.
    EXPECT_TRUE(has(error_of([&] { open_input("/etc/hostname", &root); }), "outside the data folder"));
    // Messages without the root's path.
    EXPECT_EQ(root.relative_message(root.path().string() + "/a/b.nii: bad; " + root.path().string() + ": none"),
              "a/b.nii: bad; .: none");
    EXPECT_EQ(root.relative_message(root.path().string() + "2/x"), root.path().string() + "2/x");
  });
}

TEST(ListInputFiles, EntriesLeadingOutOrNotRegularAreLeftOutAndNamed) {
  const Tree t("file_access_list");
  fs::create_directories(t.data / "series" / "deeper");
  fs::create_directories(t.outside / "dir");
  write_file(t.data / "series" / "a.dcm", "a");
  write_file(t.data / "series" / "deeper" / "b.dcm", "b");
  write_file(t.outside / "x.dcm", "x");
  write_file(t.outside / "dir" / "y.dcm", "y");
  fs::create_symlink(t.outside / "x.dcm", t.data / "series" / "x.dcm");
  fs::create_symlink(t.data / "series" / "a.dcm", t.data / "series" / "link-a.dcm");
  fs::create_directory_symlink(t.outside / "dir", t.data / "series" / "dirlink");  // leads out
  fs::create_directory_symlink(t.data / "series" / "deeper", t.data / "series" / "inlink");  // not entered
  ASSERT_EQ(::mkfifo((t.data / "series" / "pipe").c_str(), 0600), 0);
  const InputRoot root(t.data);
  std::vector<std::string> skipped;
  const auto files = list_input_files(t.data / "series", &root, &skipped);
  const std::vector<fs::path> want = {t.data / "series" / "a.dcm", t.data / "series" / "deeper" / "b.dcm",
                                      t.data / "series" / "link-a.dcm"};
  EXPECT_EQ(files, want);
  ASSERT_EQ(skipped.size(), 3u) << ::testing::PrintToString(skipped);
  std::sort(skipped.begin(), skipped.end());
  EXPECT_TRUE(has(skipped[0], "dirlink") && has(skipped[0], "outside the data folder")) << skipped[0];
  EXPECT_TRUE(has(skipped[1], "pipe") && has(skipped[1], "FIFO")) << skipped[1];
  EXPECT_TRUE(has(skipped[2], "x.dcm") && has(skipped[2], "outside the data folder")) << skipped[2];
  // Without a root the symlink out is a file like any other.
  EXPECT_EQ(list_input_files(t.data / "series", nullptr).size(), 4u);
}

// load_volume of a FIFO named like a volume (the CLI: no root) fails at once.
TEST(LoadInputs, FifoFailsAtOnceInsteadOfBlocking) {
  const Tree t("file_access_fifo_load");
  for (const char* name : {"f.nii", "f.nrrd", "f.dcm"}) {
    const fs::path p = t.data / name;
    ASSERT_EQ(::mkfifo(p.c_str(), 0600), 0);
    auto result = std::async(std::launch::async, [p] { return error_of([&] { load_volume(p); }); });
    const bool quick = result.wait_for(std::chrono::seconds(5)) == std::future_status::ready;
    if (!quick) {  // blocked in open(): a writer lets it go on
      const int w = ::open(p.c_str(), O_WRONLY | O_NONBLOCK);
      if (w >= 0) ::close(w);
    }
    const std::string e = result.get();
    EXPECT_TRUE(quick) << name << ": the load blocked on the FIFO";
    EXPECT_TRUE(has(e, name) && has(e, "FIFO")) << name << ": " << e;
  }
}

// A .nii replaced (renamed over) after its header was read: the samples
// still come from the file whose header was read.
TEST(LoadInputs, NiftiReplacedDuringTheLoadReadsTheFileItOpened) {
  const Tree t("file_access_replace_nifti");
  const Volume old_volume = int16_phantom(simple_affine());
  std::vector<std::int16_t> other(8 * 6 * 4);
  for (std::size_t n = 0; n < other.size(); ++n) other[n] = static_cast<std::int16_t>(30000 - n);
  save_volume(old_volume, t.data / "a.nii");
  save_volume(Volume::from_int16({8, 6, 4}, other, simple_affine()), t.data / "b.nii");
  OnStage swap("reading NIfTI samples", [&] { fs::rename(t.data / "b.nii", t.data / "a.nii"); });
  LoadOptions options;
  options.progress = &swap;
  Volume v;
  const std::string e = error_of([&] { v = load_volume(t.data / "a.nii", options); });
  ASSERT_TRUE(swap.done());
  ASSERT_EQ(e, "") << "the load mixed the two files";
  EXPECT_EQ(v.dims, old_volume.dims);
  for (std::int64_t n = 0; n < old_volume.voxel_count(); ++n) ASSERT_EQ(v.value(n), old_volume.value(n)) << n;
}

// A DICOM series whose files are replaced by another series' (same size,
// other values) once decoding has begun: the load fails naming a changed
// file, or yields the old series; never slices of both.
TEST(LoadInputs, DicomReplacedDuringTheLoadIsNeverAMixture) {
  const Tree t("file_access_replace_dicom");
  const std::int64_t nx = 24, ny = 20, nz = 12;
  std::vector<std::int16_t> a(static_cast<std::size_t>(nx * ny * nz)), b(a.size());
  for (std::size_t n = 0; n < a.size(); ++n) {
    a[n] = static_cast<std::int16_t>(n % 1000);
    b[n] = static_cast<std::int16_t>(2000 + n % 7);
  }
  Volume va = Volume::from_int16({nx, ny, nz}, a), vb = Volume::from_int16({nx, ny, nz}, b);
  va.modality = vb.modality = "CT";
  const auto files_a = write_dicom_series(va, t.data / "s");
  const auto files_b = write_dicom_series(vb, t.outside / "s");
  ASSERT_EQ(files_a.size(), files_b.size());
  OnStage swap("decoding DICOM slices", [&] {
    for (std::size_t i = 0; i < files_a.size(); ++i) fs::rename(files_b[i], files_a[i]);
  });
  LoadOptions options;
  options.progress = &swap;
  Volume v;
  const std::string e = error_of([&] { v = load_volume(t.data / "s", options); });
  ASSERT_TRUE(swap.done());
  if (!e.empty()) {
    EXPECT_TRUE(has(e, "changed since its header was read")) << e;
    return;
  }
  ASSERT_EQ(v.dims, va.dims);
  for (std::int64_t n = 0; n < va.voxel_count(); ++n) ASSERT_EQ(v.value(n), va.value(n)) << "voxel " << n;
}

// An NRRD data file replaced by a symlink leading out after the header was
// read (its name checked then): under a root, it is refused when opened.
TEST(LoadInputs, NrrdDataFileSwappedForALinkOutIsRefused) {
  in_both_modes([](bool fallback) {
    const Tree t(fallback ? "file_access_replace_nrrd_fallback" : "file_access_replace_nrrd");
    std::string raw;
    for (int n = 0; n < 12; ++n) raw += static_cast<char>(0), raw += static_cast<char>(n);
    write_file(t.data / "d1.raw", raw);
    write_file(t.data / "d2.raw", raw);
    write_file(t.outside / "secret.raw", std::string(24, '\x7f'));
    write_file(t.data / "h.nhdr", "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 4 3 2\nendian: big\nencoding: raw\n"
                                  "data file: LIST 2\nd1.raw\nd2.raw\n");
    OnStage swap("reading NRRD data", [&] {
      fs::remove(t.data / "d2.raw");
      fs::create_symlink(t.outside / "secret.raw", t.data / "d2.raw");
  });
  const InputRoot root(t.data);
  LoadOptions options;
  options.progress = &swap;
  options.root = &root;
  const std::string e = error_of([&] { load_volume(t.data / "h.nhdr", options); });
  ASSERT_TRUE(swap.done());
  EXPECT_TRUE(has(e, "d2.raw") && has(e, "outside the data folder")) << e;
  });
}

}  // namespace
}  // namespace isocast::iotest
