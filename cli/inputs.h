// What the rendering commands (render, composite, project) read: a text
// file, and the volume (or the built-in head phantom when none is given).
#pragma once

#include <filesystem>
#include <string>

#include <CLI/CLI.hpp>

#include "io/load.h"
#include "io/load_identity.h"
#include "core/volume.h"

namespace isocast::cli {

// The whole file; IoError "cannot open the <what>" naming the path.
std::string read_text(const std::filesystem::path& path, const char* what);

// Which volume of the input: --series (a SeriesInstanceUID, io's "UID#2",
// or a SeriesNumber), --volume-index, --allow-nonuniform.
struct VolumeChoice {
  std::string series;
  int volume_index = 0;
  bool allow_nonuniform = false;
};
void add_volume_choice(CLI::App* cmd, VolumeChoice* choice);

// The LoadOptions of a choice; a SeriesNumber is resolved to its UID from
// input's headers (std::invalid_argument "series.number: ..." naming the
// numbers there are, when none or several have it).
LoadOptions load_options(const std::string& input, const VolumeChoice& choice);

// load_volume(input, load_options(input, choice)); the head phantom (or the
// first phantom there is) when input is empty. *identity as below.
Volume load_input(const std::string& input, const VolumeChoice& choice, SourceIdentity* identity = nullptr);

// load_volume(input) with the series chosen by UID (or number) when given; the head
// phantom (or the first phantom there is) when input is empty. *identity
// (when given): the input's files as named before the load and as the load
// read them (absolute paths; empty for a phantom).
Volume load_input(const std::string& input, const std::string& series, SourceIdentity* identity = nullptr);

}  // namespace isocast::cli
