// Parsing JSON that comes from clients or users (scenes, changes,
// projections, request bodies, the server's configuration): the nesting is
// bounded on the bytes before a json tree is built (nlohmann-json dumps,
// compares and copies values recursively, so ~100k nested arrays overflow
// the stack), and errors are worded here, not in the library's text.
#pragma once

#include <cstddef>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <string_view>

namespace isocast {

// Deeper than any scene, projection or configuration needs (they nest 4).
inline constexpr int kMaxJsonDepth = 64;

// The byte offset of the '[' or '{' that opens level max_depth + 1
// (strings skipped, backslash escapes honoured), or std::string_view::npos
// when the text nests at most max_depth. Linear, no allocation; malformed
// text is left to the parser.
std::size_t json_too_deep_at(std::string_view text, int max_depth = kMaxJsonDepth);

// json_too_deep_at, then nlohmann's parser. Throws std::invalid_argument
// "<what>: nests deeper than 64 levels of arrays and objects (at byte N)",
// "<what>: not valid JSON (at byte N)" or "<what>: not valid JSON (number
// overflow: ...)" (1e400).
nlohmann::json parse_json(std::string_view text, const std::string& what);

}  // namespace isocast
