// Loading speed and peak memory of isocast's loader (load_volume, the path
// `isocast render`, `convert` and `serve` call) against, in the same run:
//   - a plain read of the same bytes into fresh memory (every file of a
//     DICOM folder), the floor any loader pays, into 4 KB pages and into
//     memory advised for transparent huge pages (what numpy does);
//   - nibabel (NIfTI: `nibabel.load(path, mmap=False)` and its data array,
//     scaling applied), when a python3 with nibabel is found;
//   - dcm2niix (DICOM folders: converts into a temporary folder, -z n).
// Each measurement runs in a fresh process (this program re-executed, or
// the peer), so the peak RSS (wait4's ru_maxrss) is that of one load.
// Times: best of --repeat runs; "in-process" is the time the process itself
// measures around the load (no process start), "wall" the whole process.
// Not a Google Benchmark: the peers are other programs.
//
//   build/bench/load_bench [--repeat N] FILE_OR_FOLDER...
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "io/error.h"
#include "io/load.h"

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

std::vector<fs::path> files_of(const fs::path& input) {
  std::vector<fs::path> files;
  if (fs::is_directory(input)) {
    for (const auto& e : fs::recursive_directory_iterator(input))
      if (e.is_regular_file()) files.push_back(e.path());
    std::sort(files.begin(), files.end());
  } else {
    files.push_back(input);
  }
  return files;
}

std::uint64_t bytes_of(const fs::path& input) {
  std::uint64_t n = 0;
  for (const fs::path& f : files_of(input)) n += fs::file_size(f);
  return n;
}

// --- children: print the in-process milliseconds on stdout ---------------

// huge: advise the buffers for transparent huge pages before reading into
// them, as numpy does for large arrays and isocast does for its samples.
int child_read(const fs::path& input, bool huge) {
  const auto t0 = Clock::now();
  std::vector<std::unique_ptr<unsigned char[]>> kept;  // fresh memory, kept until the end
  for (const fs::path& f : files_of(input)) {
    const int fd = ::open(f.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) return 1;
    struct stat st {};
    ::fstat(fd, &st);
    auto buf = std::make_unique_for_overwrite<unsigned char[]>(static_cast<std::size_t>(st.st_size));
    if (huge) {
      const std::uintptr_t page = std::uintptr_t{2} << 20, a = reinterpret_cast<std::uintptr_t>(buf.get());
      const std::uintptr_t first = (a + page - 1) & ~(page - 1), last = (a + st.st_size) & ~(page - 1);
      if (last > first) ::madvise(reinterpret_cast<void*>(first), last - first, MADV_HUGEPAGE);
    }
    std::size_t got = 0;
    while (got < static_cast<std::size_t>(st.st_size)) {
      const ssize_t n = ::read(fd, buf.get() + got, static_cast<std::size_t>(st.st_size) - got);
      if (n <= 0) break;
      got += static_cast<std::size_t>(n);
    }
    ::close(fd);
    kept.push_back(std::move(buf));
  }
  std::printf("%.3f\n", ms_since(t0));
  return 0;
}

int child_isocast(const fs::path& input) {
  const auto t0 = Clock::now();
  isocast::LoadOptions options;
  options.allow_nonuniform = true;
  const isocast::Volume v = isocast::load_volume(input, options);
  const double ms = ms_since(t0);
  std::printf("%.3f %lldx%lldx%lld %s\n", ms, static_cast<long long>(v.dims[0]),
              static_cast<long long>(v.dims[1]), static_cast<long long>(v.dims[2]),
              isocast::to_string(v.type()));
  return 0;
}

// --- the parent -----------------------------------------------------------

struct Run {
  bool ok = false;
  double inner_ms = -1;  // as the child printed it (-1: none)
  double wall_ms = 0;
  double rss_mb = 0;
  std::string out;
};

// timed: the child prints its in-process milliseconds first.
Run run(const std::vector<std::string>& argv, bool timed = true) {
  int pipefd[2];
  Run r;
  if (::pipe(pipefd) != 0) return r;
  const auto t0 = Clock::now();
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::dup2(pipefd[1], 1);
    const int null = ::open("/dev/null", O_WRONLY);
    if (null >= 0) ::dup2(null, 2);
    ::close(pipefd[0]);
    std::vector<char*> args;
    for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
    args.push_back(nullptr);
    if (argv[0] == "self") ::execv("/proc/self/exe", args.data());
    else ::execvp(args[0], args.data());
    ::_exit(127);
  }
  ::close(pipefd[1]);
  char buf[512];
  ssize_t n;
  while ((n = ::read(pipefd[0], buf, sizeof buf)) > 0) r.out.append(buf, static_cast<std::size_t>(n));
  ::close(pipefd[0]);
  int status = 0;
  struct rusage ru {};
  ::wait4(pid, &status, 0, &ru);
  r.wall_ms = ms_since(t0);
  r.rss_mb = ru.ru_maxrss / 1024.0;
  r.ok = WIFEXITED(status) && WEXITSTATUS(status) == 0;
  if (timed && r.ok && !r.out.empty()) r.inner_ms = std::atof(r.out.c_str());
  return r;
}

struct Best {
  Run best;
  int runs = 0;
};

Best best_of(int repeat, const std::vector<std::string>& argv, bool timed = true) {
  Best b;
  for (int i = 0; i < repeat; ++i) {
    Run r = run(argv, timed);
    if (!r.ok) return b;
    const double key = r.inner_ms >= 0 ? r.inner_ms : r.wall_ms;
    const double old = b.best.inner_ms >= 0 ? b.best.inner_ms : b.best.wall_ms;
    if (b.runs == 0 || key < old) b.best = r;
    ++b.runs;
  }
  return b;
}

std::optional<std::string> python_with_nibabel() {
  for (const char* py : {"python3", "/usr/bin/python3"})
    if (run({py, "-c", "import nibabel, numpy"}).ok) return std::string(py);
  return std::nullopt;
}

bool have(const char* program) {
  return run({"sh", "-c", std::string("command -v ") + program + " >/dev/null"}).ok;
}

const char* kNibabel =
    "import sys, time, numpy as np, nibabel as nib\n"
    "t = time.perf_counter()\n"
    "a = np.asanyarray(nib.load(sys.argv[1], mmap=False).dataobj)\n"
    "print((time.perf_counter() - t) * 1e3, a.shape, a.dtype)\n";

void row(const char* what, const Best& b, double base_ms) {
  if (b.runs == 0) {
    std::printf("  %-22s failed\n", what);
    return;
  }
  const Run& r = b.best;
  const double t = r.inner_ms >= 0 ? r.inner_ms : r.wall_ms;
  std::printf("  %-22s %10.1f %8.2f %10.1f %10.1f\n", what, t, base_ms > 0 ? t / base_ms : 0.0,
              r.wall_ms, r.rss_mb);
}

int parent(int repeat, const std::vector<fs::path>& inputs) {
  const auto python = python_with_nibabel();
  const bool dcm2niix = have("dcm2niix");
  for (const fs::path& input : inputs) {
    const bool folder = fs::is_directory(input);
    const std::uint64_t bytes = bytes_of(input);
    const Best plain = best_of(repeat, {"self", "--child-read", input.string()});
    const Best huge = best_of(repeat, {"self", "--child-read-huge", input.string()});
    const Best iso = best_of(repeat, {"self", "--child-isocast", input.string()});
    std::string shape = iso.runs ? iso.best.out.substr(iso.best.out.find(' ') + 1) : "load failed\n";
    std::printf("%s: %zu file(s), %.1f MB on disk; isocast: %s", input.c_str(),
                files_of(input).size(), bytes / 1e6, shape.c_str());
    std::printf("  %-22s %10s %8s %10s %10s\n", "", "ms", "ratio", "wall ms", "peak MB");
    // The ratio is against the faster of the two plain reads.
    double base = plain.runs ? plain.best.inner_ms : 0;
    if (huge.runs && (base <= 0 || huge.best.inner_ms < base)) base = huge.best.inner_ms;
    row("plain read", plain, base);
    row("plain read, huge pages", huge, base);
    row("isocast load_volume", iso, base);
    const std::string name = input.filename().string();
    const bool nifti = name.ends_with(".nii") || name.ends_with(".nii.gz");
    if (nifti && python) row("nibabel", best_of(repeat, {*python, "-c", kNibabel, input.string()}), base);
    if (nifti && !python) std::printf("  nibabel: no python3 with nibabel found\n");
    if (folder && dcm2niix) {
      const fs::path out = fs::temp_directory_path() / ("isocast_load_bench_" + std::to_string(::getpid()));
      fs::create_directories(out);
      const Best d = best_of(repeat, {"dcm2niix", "-z", "n", "-o", out.string(), "-f", "%s_%r",
                                      input.string()},
                             false);
      fs::remove_all(out);
      row("dcm2niix (wall)", d, base);
    }
    if (folder && !dcm2niix) std::printf("  dcm2niix: not found\n");
    std::printf("  (ms: in-process, best of %d; ratio against the faster plain read; dcm2niix: wall)\n\n", repeat);
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    if (argc == 3 && std::strcmp(argv[1], "--child-read") == 0) return child_read(argv[2], false);
    if (argc == 3 && std::strcmp(argv[1], "--child-read-huge") == 0) return child_read(argv[2], true);
    if (argc == 3 && std::strcmp(argv[1], "--child-isocast") == 0) return child_isocast(argv[2]);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s\n", e.what());
    return 1;
  }
  int repeat = 3;
  std::vector<fs::path> inputs;
  for (int i = 1; i < argc; ++i) {
    if (std::strcmp(argv[i], "--repeat") == 0 && i + 1 < argc) repeat = std::max(1, std::atoi(argv[++i]));
    else inputs.emplace_back(argv[i]);
  }
  if (inputs.empty()) {
    std::fprintf(stderr, "usage: load_bench [--repeat N] FILE_OR_FOLDER...\n");
    return 2;
  }
  return parent(repeat, inputs);
}
