// What the rendering commands (render, composite, project) read: a text
// file, and the volume (or the built-in head phantom when none is given).
#pragma once

#include <filesystem>
#include <string>

#include "io/load_identity.h"
#include "io/volume.h"

namespace isocast::cli {

// The whole file; IoError "cannot open the <what>" naming the path.
std::string read_text(const std::filesystem::path& path, const char* what);

// load_volume(input) with the series chosen by UID when given; the head
// phantom (or the first phantom there is) when input is empty. *identity
// (when given): the input's files as named before the load and as the load
// read them (absolute paths; empty for a phantom).
Volume load_input(const std::string& input, const std::string& series, SourceIdentity* identity = nullptr);

}  // namespace isocast::cli
