#include "tests/common/testing.h"

#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <cstdlib>

namespace isocast::testing {

std::filesystem::path real_data(const std::string& relative) {
  const char* env = std::getenv("ISOCAST_REAL_DATA");
  std::filesystem::path base = env && *env ? env : ISOCAST_REAL_DATA_DIR;
  return relative.empty() ? base : base / relative;
}

bool have_real_data() { return std::filesystem::is_directory(real_data()); }

std::filesystem::path scratch_dir(const std::string& name) {
  auto dir = std::filesystem::path(ISOCAST_BINARY_DIR) / "test-scratch" / name;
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
