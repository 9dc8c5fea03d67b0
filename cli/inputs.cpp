#include "cli/inputs.h"

#include <fstream>
#include <sstream>

#include "io/error.h"
#include "io/load.h"
#include "samples/phantoms.h"
#include "server/series_list.h"

namespace isocast::cli {

std::string read_text(const std::filesystem::path& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw IoError(path.string(), std::string("cannot open the ") + what);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

void add_volume_choice(CLI::App* cmd, VolumeChoice* choice) {
  cmd->add_option("--series", choice->series,
                  "DICOM series, when the folder holds several: its SeriesInstanceUID or SeriesNumber");
  cmd->add_option("--volume-index", choice->volume_index, "Volume of a 4D file or DICOM time series (from 0)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_flag("--allow-nonuniform", choice->allow_nonuniform,
                "Load DICOM series with irregular slice spacing (the deviation is a warning)");
}

LoadOptions load_options(const std::string& input, const VolumeChoice& choice) {
  LoadOptions load;
  load.volume_index = choice.volume_index;
  load.allow_nonuniform = choice.allow_nonuniform;
  if (is_series_number(choice.series))
    load.series_uid = series_uid_of_number(list_series(input, load), std::stol(choice.series));
  else if (!choice.series.empty())
    load.series_uid = choice.series;
  return load;
}

Volume load_input(const std::string& input, const std::string& series, SourceIdentity* identity) {
  return load_input(input, VolumeChoice{series}, identity);
}

Volume load_input(const std::string& input, const VolumeChoice& choice, SourceIdentity* identity) {
  if (input.empty()) {
    for (const PhantomInfo& p : phantom_list())
      if (p.name == "head") return make_phantom("head");
    return make_phantom(phantom_list().at(0).name);
  }
  LoadOptions load = load_options(input, choice);
  const auto progress = make_terminal_progress();  // a bar with MB/s on a terminal
  load.progress = progress.get();
  if (!identity) return load_volume(input, load);
  ReadLog read;
  load.read_log = &read;
  SourceIdentity named = identify(std::filesystem::absolute(input));
  Volume v = load_volume(input, load);
  std::vector<FileStamp> files = read.files();
  for (FileStamp& f : files) f.path = std::filesystem::absolute(f.path);
  named.add(files);
  *identity = std::move(named);
  return v;
}

}  // namespace isocast::cli
