// Every filter the tests loop over: the named presets plus family members
// that make the claimed conditions differ (B = C = 0 does not reproduce
// lines; B = 1/2, C = 0.1 is neither interpolating nor line-reproducing).
#pragma once

#include <memory>
#include <vector>

#include "render/filter.h"

namespace isocast::testing {

inline std::vector<FilterSpec> all_filter_specs() {
  std::vector<FilterSpec> specs;
  for (const auto& n : filter_preset_names()) specs.push_back(FilterSpec{n, {}, {}, {}});
  specs.push_back(FilterSpec{"cubic", 0.0, 0.0, {}});
  specs.push_back(FilterSpec{"cubic", 0.5, 0.1, {}});
  specs.push_back(FilterSpec{"cubic", 0.0, 0.75, {}});
  specs.push_back(FilterSpec{"quartic", {}, {}, -0.5});
  specs.push_back(FilterSpec{"quartic", {}, {}, 1.0});
  return specs;
}

inline std::vector<std::unique_ptr<Filter>> all_filters() {
  std::vector<std::unique_ptr<Filter>> filters;
  for (const auto& s : all_filter_specs()) filters.push_back(make_filter(s));
  return filters;
}

}  // namespace isocast::testing
