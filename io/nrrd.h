// NRRD (.nrrd attached, .nhdr detached; raw, gzip or ascii; either endianness).
//
// Reading: "type" (every scalar spelling), "dimension" 2 to 4 (a 4D file
// loads LoadOptions::volume_index along its one non-spatial axis, with a
// warning), "sizes", "endian", "encoding", "space" / "space dimension",
// "space directions", "space origin" (mapped to LPS: left-posterior-superior,
// right-anterior-superior, left-anterior-superior and the LPS/RAS/LAS
// spellings; scanner-xyz and 3D-*-handed are taken as LPS with a warning),
// "spacings" when there is no space, "line skip", "byte skip" (-1: data at
// the end of a raw file) and "data file" as one name, as "LIST [subdim]"
// (one name per remaining header line) or as "pattern min max step
// [subdim]". A relative data file is taken from the header's folder and may
// not leave it (neither by ".." nor through a symlink); absolute names are
// allowed. NaN / infinite samples follow LoadOptions::non_finite.
#pragma once

#include <filesystem>

#include "io/load_options.h"

namespace isocast {

enum class NrrdEncoding { Raw, Gzip };

Volume load_nrrd(const std::filesystem::path& path, const LoadOptions& options);
// The header only (dims, sample type from "type", affine, content as the
// description, warnings): no data file is opened.
SeriesInfo describe_nrrd(const std::filesystem::path& path, const LoadOptions& options);

// Writes an attached .nrrd in LPS ("space: left-posterior-superior"), int16
// or float32 samples in the host's byte order. Atomic: a temporary file in
// the same folder, renamed into place.
void save_nrrd(const Volume& volume, const std::filesystem::path& path,
               NrrdEncoding encoding = NrrdEncoding::Gzip);

}  // namespace isocast
