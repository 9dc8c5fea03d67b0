#include "render/json_text.h"

#include <nlohmann/json.hpp>
#include <stdexcept>

namespace isocast {

std::size_t json_too_deep_at(std::string_view text, int max_depth) {
  int depth = 0;
  bool in_string = false;
  for (std::size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (in_string) {
      if (c == '\\') ++i;  // the escaped byte cannot end the string
      else if (c == '"') in_string = false;
    } else if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > max_depth) return i;
    } else if ((c == ']' || c == '}') && depth > 0) {
      --depth;
    }
  }
  return std::string_view::npos;
}

nlohmann::json parse_json(std::string_view text, const std::string& what) {
  if (const std::size_t at = json_too_deep_at(text); at != std::string_view::npos)
    throw std::invalid_argument(what + ": nests deeper than " + std::to_string(kMaxJsonDepth) +
                                " levels of arrays and objects (at byte " + std::to_string(at) + ")");
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::parse_error& e) {
    // e.byte counts from 1; the offset of the offending byte from 0.
    const std::size_t at = e.byte > 0 ? e.byte - 1 : 0;
    throw std::invalid_argument(what + ": not valid JSON (at byte " + std::to_string(at) + ")");
  } catch (const nlohmann::json::exception&) {  // out_of_range: numbers such as 1e400
    throw std::invalid_argument(what + ": not valid JSON (number overflow: a number past the range of a double)");
  }
}

}  // namespace isocast
