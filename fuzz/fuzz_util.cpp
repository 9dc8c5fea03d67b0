#include "fuzz/fuzz_util.h"

#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <vector>

namespace isocast::fuzz {

std::filesystem::path scratch_file(const std::string& stem, const std::string& extension) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::path dir = fs::is_directory("/dev/shm", ec) ? fs::path("/dev/shm") : fs::temp_directory_path();
  fs::path file = dir / (stem + "-" + std::to_string(::getpid()) + extension);
  // Removed at exit (a crash leaves it; the next run overwrites it).
  static std::vector<fs::path> made;
  if (made.empty()) std::atexit([] {
    std::error_code ignored;
    for (const auto& f : made) fs::remove(f, ignored);
  });
  made.push_back(file);
  return file;
}

void write_input(const std::filesystem::path& file, const std::uint8_t* data, std::size_t size) {
  std::ofstream out(file, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  out.close();
  if (!out) {
    std::fprintf(stderr, "fuzz: cannot write %s\n", file.c_str());
    std::abort();
  }
}

}  // namespace isocast::fuzz
