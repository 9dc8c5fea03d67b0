// Shared by the three sources of io/dicom_file.h: dicom_header.cpp (the
// header pass), dicom_codecs.cpp (decoding frames) and dicom_structure.cpp
// (the structure pre-scan). Internal to io/.
#pragma once

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dctagkey.h>

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>

#include "io/dicom_tags.h"
#include "io/file_access.h"

class DcmItem;
class DcmFileFormat;

namespace isocast::dicom::parts {

DcmTagKey key(Tag t);
bool has_dicm_magic(const std::filesystem::path& path);
std::optional<std::uint16_t> get_us(DcmItem* item, Tag t);
// ", stopped in or after PixelData (7FE0,0010)": where a broken file ends.
std::string last_element(DcmFileFormat& ff);

// --- From the structure pre-scan (dicom_structure.cpp) ---

enum class Syntax { ImplicitLittle, ExplicitLittle, ExplicitBig };

struct ElementHeader {
  std::uint16_t group = 0, element = 0;
  char vr[2] = {0, 0};  // explicit VR only
  std::uint32_t length = 0;
};
// Where the top-level PixelData value lies (defined length only).
struct PixelLocation {
  int found = 0;  // how many top-level PixelData elements with a defined length
  std::uint64_t offset = 0, length = 0;
};
// What the pre-scan learnt of the pixel data, for read_header and decode_frames.
struct PixelScan {
  PixelLocation where;
  Syntax syntax = Syntax::ExplicitLittle;
  bool deflated = false;
};
// check_structure of an open file (read through its /proc/self/fd name).
std::string check_open_structure(const InputFile& input, PixelScan* scan = nullptr);

}  // namespace isocast::dicom::parts
