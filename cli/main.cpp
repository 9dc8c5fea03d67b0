// isocast: the command-line front end over the io/, render/ and samples/ libraries.
#include <algorithm>
#include <cstdio>
#include <cstring>
#include <exception>
#include <string>
#include <utility>
#include <vector>

#include "cli/command.h"
#include "core/memory_policy.h"

namespace isocast::cli {
namespace {

std::vector<std::pair<const char*, Registrar>>& registry() {
  static std::vector<std::pair<const char*, Registrar>> r;
  return r;
}

}  // namespace

bool register_command(const char* name, Registrar registrar) {
  registry().emplace_back(name, registrar);
  return true;
}

int& exit_code() {
  static int code = 0;
  return code;
}

}  // namespace isocast::cli

int main(int argc, char** argv) {
  using namespace isocast::cli;
  isocast::keep_freed_frame_memory();  // frames reuse freed buffers (render --repeat, serve)
  CLI::App app{"isocast: iso-surface volume rendering of CT and MR volumes"};
  app.require_subcommand(1);
  app.set_version_flag("--version", "isocast 0.1.0");
  auto& reg = registry();
  // Fixed order in --help, whatever the static initialisation order was.
  std::sort(reg.begin(), reg.end(),
            [](const auto& a, const auto& b) { return std::strcmp(a.first, b.first) < 0; });
  for (auto& [name, fn] : reg) fn(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "isocast: error: %s\n", e.what());
    return 1;
  }
  return exit_code();
}
