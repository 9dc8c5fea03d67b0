// libFuzzer: one input = JSON text, given to parse_scene and, over a
// two-tissue scene, to apply_changes. Besides "no crash and only
// std::invalid_argument", it checks that an accepted scene round-trips:
// scene_to_json(parse_scene(scene_to_json(s))) == scene_to_json(s).
#include <cstdint>
#include <cstdio>
#include <stdexcept>
#include <string>

#include "render/scene.h"
#include "render/scene_json.h"

namespace {

void check_round_trip(const isocast::Scene& s) {
  const std::string once = isocast::scene_to_json(s);
  const std::string twice = isocast::scene_to_json(isocast::parse_scene(once));
  if (once != twice) {
    std::fprintf(stderr, "scene JSON does not round-trip:\n%s\n%s\n", once.c_str(), twice.c_str());
    __builtin_trap();
  }
}

isocast::Scene two_tissues() {
  isocast::Scene s;
  s.tissues.resize(2);
  s.tissues[0].iso = -500;
  s.tissues[1].iso = 400;
  return s;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    check_round_trip(isocast::parse_scene(text));
  } catch (const std::invalid_argument&) {
  }
  try {
    check_round_trip(isocast::apply_changes(two_tissues(), text));
  } catch (const std::invalid_argument&) {
  }
  return 0;
}
