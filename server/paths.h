// Confining client-supplied paths to the data folder.
#pragma once

#include <filesystem>
#include <string>

namespace isocast::server {

enum class PathCheck { Ok, Outside, Missing, Invalid };

// Resolves `relative` under `root` (both through weakly_canonical, so
// symlinks are followed) and accepts it only when the result lies inside
// root. Absolute paths and empty paths are Invalid; "..", or a symlink
// leading out, give Outside; a path that does not exist, Missing.
PathCheck confine(const std::filesystem::path& root, const std::string& relative,
                  std::filesystem::path* resolved);

}  // namespace isocast::server
