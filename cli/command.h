// Sub-commands of the `isocast` executable. Each cmd_*.cpp registers itself:
//   ISOCAST_COMMAND(add_info_command);
// where add_info_command(CLI::App&) creates the sub-command and its callback.
// A callback returns by setting cli::exit_code() or throwing (the message is
// printed as "isocast: error: ..." and the exit status is 1).
#pragma once

#include <CLI/CLI.hpp>

namespace isocast::cli {

using Registrar = void (*)(CLI::App&);
bool register_command(const char* name, Registrar registrar);
int& exit_code();

}  // namespace isocast::cli

#define ISOCAST_COMMAND(name, fn) \
  static const bool fn##_registered_ = ::isocast::cli::register_command(name, fn)
