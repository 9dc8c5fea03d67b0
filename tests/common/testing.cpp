#include "tests/common/testing.h"

#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iostream>

namespace isocast::testing {

std::filesystem::path real_data(const std::string& relative) {
  const char* env = std::getenv("ISOCAST_REAL_DATA");
  std::filesystem::path base = env && *env ? env : ISOCAST_REAL_DATA_DIR;
  return relative.empty() ? base : base / relative;
}

bool have_real_data() { return std::filesystem::is_directory(real_data()); }

bool in_ci() {
  const char* ci = std::getenv("CI");
  return ci && std::strcmp(ci, "true") == 0;
}

namespace {
// "Suite.Test" of the running test, "" outside one.
std::string current_test() {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  return info ? std::string(info->test_suite_name()) + "." + info->name() : "";
}
}  // namespace

namespace {

// A binary that ran its tests without a failure but skipped some exits
// with kSkipExitCode (ctest: SKIP_RETURN_CODE, shown as Skipped, not
// Passed); with any failure, the usual non-zero status stands, so a skip
// never hides a failure.
constexpr int kSkipExitCode = 77;
bool g_only_skips = false;

void exit_as_skipped() {
  if (!g_only_skips) return;
  std::fflush(nullptr);
  std::_Exit(kSkipExitCode);
}

class SkipExitCode : public ::testing::EmptyTestEventListener {
  // Registered once the tests start, after gtest's own statics exist, so
  // it runs before they are destroyed.
  void OnTestProgramStart(const ::testing::UnitTest&) override { std::atexit(exit_as_skipped); }
  void OnTestProgramEnd(const ::testing::UnitTest& u) override {
    g_only_skips = u.Passed() && u.skipped_test_count() > 0;
  }
};

const bool g_skip_exit_code_installed = [] {
  ::testing::UnitTest::GetInstance()->listeners().Append(new SkipExitCode);
  return true;
}();

}  // namespace

std::string announce_skip(const std::string& reason) {
  (void)g_skip_exit_code_installed;
  const std::string line = "isocast-skip: " + current_test() + ": " + reason;
  std::cerr << line << std::endl;
  return line;
}

std::filesystem::path scratch_dir(const std::string& name) {
  const std::string test = current_test();
  auto dir = std::filesystem::path(ISOCAST_BINARY_DIR) / "test-scratch" / (test.empty() ? "no-test" : test) / name;
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

std::filesystem::path isocast_exe() {
  return std::filesystem::path(ISOCAST_BINARY_DIR) / "cli" / "isocast";
}

int run(const std::string& command, std::string* output) {
  std::string cmd = command + " 2>&1";
  FILE* pipe = popen(cmd.c_str(), "r");
  if (!pipe) return -1;
  std::array<char, 4096> buf;
  std::string out;
  size_t n;
  while ((n = fread(buf.data(), 1, buf.size(), pipe)) > 0) out.append(buf.data(), n);
  const int status = pclose(pipe);
  if (output) *output = std::move(out);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

}  // namespace isocast::testing
