// DICOM text as UTF-8 (PS3.5 6.1): string values are bytes in the file's
// SpecificCharacterSet (0008,0005), e.g. ISO_IR 100 (Latin-1), ISO_IR 192
// (UTF-8), GB18030; descriptions reach JSON, which must be valid UTF-8.
#pragma once

#include <string>
#include <string_view>

namespace isocast::dicom {

// True when s is well-formed UTF-8 (no overlong forms, surrogates or code
// points above U+10FFFF).
bool is_utf8(std::string_view s);

// `raw` (a value of a text VR) converted from `charset` (the value of
// SpecificCharacterSet, backslashes and all; empty: the default
// repertoire) to UTF-8 by DCMTK's DcmSpecificCharacterSet (iconv on
// Debian 12). Always returns valid UTF-8: when the charset is unknown or
// the bytes are not valid in it, the value is kept if it is UTF-8 already,
// else read as ISO_IR 100 (Latin-1, every byte a character), and `note`
// says so (left empty when the conversion was clean).
std::string text_to_utf8(const std::string& raw, const std::string& charset, std::string* note);

}  // namespace isocast::dicom
