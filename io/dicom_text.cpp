#include "io/dicom_text.h"

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcspchrs.h>

#include <algorithm>
#include <cstdint>

namespace isocast::dicom {
namespace {

std::string latin1_to_utf8(const std::string& raw) {
  std::string out;
  out.reserve(raw.size() * 2);
  for (unsigned char c : raw) {
    if (c < 0x80) {
      out += static_cast<char>(c);
    } else {
      out += static_cast<char>(0xC0 | c >> 6);
      out += static_cast<char>(0x80 | (c & 0x3F));
    }
  }
  return out;
}

}  // namespace

bool is_utf8(std::string_view s) {
  std::size_t i = 0;
  while (i < s.size()) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c < 0x80) {
      ++i;
      continue;
    }
    int n = 0;
    std::uint32_t cp = 0;
    if ((c & 0xE0) == 0xC0) n = 1, cp = c & 0x1F;
    else if ((c & 0xF0) == 0xE0) n = 2, cp = c & 0x0F;
    else if ((c & 0xF8) == 0xF0) n = 3, cp = c & 0x07;
    else return false;
    if (i + static_cast<std::size_t>(n) >= s.size()) return false;  // truncated sequence
    for (int k = 1; k <= n; ++k) {
      const auto d = static_cast<unsigned char>(s[i + static_cast<std::size_t>(k)]);
      if ((d & 0xC0) != 0x80) return false;
      cp = cp << 6 | (d & 0x3F);
    }
    static constexpr std::uint32_t kMin[4] = {0, 0x80, 0x800, 0x10000};
    if (cp < kMin[n] || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return false;
    i += static_cast<std::size_t>(n) + 1;
  }
  return true;
}

std::string text_to_utf8(const std::string& raw, const std::string& charset, std::string* note) {
  if (note) note->clear();
  const bool ascii = std::all_of(raw.begin(), raw.end(), [](char c) { return static_cast<unsigned char>(c) < 0x80 && c != 0x1B; });
  if (ascii) return raw;  // the same in every character set DICOM allows (ESC starts ISO 2022 switching)
  std::string why;
  if (charset.empty() || charset == "ISO_IR 6") {
    why = "no SpecificCharacterSet (0008,0005) for its non-ASCII bytes";
  } else {
    DcmSpecificCharacterSet converter;
    OFCondition c = converter.selectCharacterSet(charset.c_str());
    OFString out;
    if (c.good()) c = converter.convertString(OFString(raw.data(), raw.size()), out);
    if (c.good() && is_utf8(std::string_view(out.c_str(), out.length())))
      return std::string(out.c_str(), out.length());
    why = "SpecificCharacterSet (0008,0005) " + charset + (c.good() ? "" : std::string(": ") + c.text());
  }
  if (is_utf8(raw)) {
    if (note) *note = why + "; kept as UTF-8";
    return raw;
  }
  if (note) *note = why + "; read as ISO_IR 100 (Latin-1)";
  return latin1_to_utf8(raw);
}

}  // namespace isocast::dicom
