#include "cli/inputs.h"

#include <fstream>
#include <sstream>

#include "io/error.h"
#include "io/load.h"
#include "samples/phantoms.h"

namespace isocast::cli {

std::string read_text(const std::filesystem::path& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw IoError(path.string(), std::string("cannot open the ") + what);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

Volume load_input(const std::string& input, const std::string& series, SourceIdentity* identity) {
  if (input.empty()) {
    for (const PhantomInfo& p : phantom_list())
      if (p.name == "head") return make_phantom("head");
    return make_phantom(phantom_list().at(0).name);
  }
  LoadOptions load;
  if (!series.empty()) load.series_uid = series;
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
