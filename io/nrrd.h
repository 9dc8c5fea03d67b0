// NRRD (.nrrd attached, .nhdr detached; raw or gzip; either endianness).
#pragma once

#include <filesystem>

#include "io/load.h"

namespace isocast {

Volume load_nrrd(const std::filesystem::path& path, const LoadOptions& options);
void save_nrrd(const Volume& volume, const std::filesystem::path& path);

}  // namespace isocast
