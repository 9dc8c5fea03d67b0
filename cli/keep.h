// The kept buffers of a render (Bosma 2000, ch. 8.6, 8.7), shared by
// `isocast render --keep DIR` and `isocast composite --keep DIR`: DIR holds
// scene.json, keep.json ({"input": path, "series": uid, "identity": the
// input's files as the render read them, io/load_identity.h}) and per tissue t
// and layer l the EXRs tissue<t>_layer<l>_depth, tissue<t>_layer<l>_normal
// {x,y,z}, tissue<t>_count, tissue<t>_known_lo and tissue<t>_known_hi
// (CONVENTIONS.md: mm along the ray, +inf where there is no layer; the
// known interval is +inf, -inf where the cut planes kept nothing of the ray
// and it was not cast, render/layers.h).
#pragma once

#include <filesystem>
#include <string>

#include "io/load_identity.h"
#include "render/layers.h"
#include "render/scene.h"

namespace isocast::cli {

// Creates dir (and parents) and writes the scene, the input (with its
// identity) and the frame.
void write_kept(const std::filesystem::path& dir, const Scene& scene, const LayerFrame& frame,
                const std::string& input, const std::string& series, const SourceIdentity& identity);

// The input a kept folder was rendered from.
struct KeptInput {
  std::string input, series;
};

// Reads dir/keep.json and refuses (IoError naming the file and what
// changed) when the input's files are not those the layers were rendered
// from: replaced, rewritten (size, inode, mtime, ctime, header bytes),
// missing, or, for a folder, with files added or removed. A kept folder
// without an identity of its input (kept before it was recorded) is refused
// too, unless its input is a built-in phantom.
KeptInput read_kept_input(const std::filesystem::path& dir);

// The frame kept in dir for `scene` (its size, tissues and layers);
// IoError naming the file when one is missing, differs in size or holds a
// layer count out of range.
LayerFrame read_kept_frame(const std::filesystem::path& dir, const Scene& scene);

}  // namespace isocast::cli
