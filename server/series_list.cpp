#include "server/series_list.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace isocast {
namespace {

namespace fs = std::filesystem;

// Negative zeros print as 0.
double tidy(double x) { return x == 0 ? 0.0 : x; }

}  // namespace

std::vector<NumberedSeries> list_series(const fs::path& path, const LoadOptions& options,
                                        std::vector<std::string>* unreadable) {
  std::vector<NumberedSeries> out;
  for (SeriesInfo& s : describe(path, options, unreadable)) {
    const std::optional<long> number = s.series_number;
    out.push_back({std::move(s), number});
  }
  std::stable_sort(out.begin(), out.end(), [](const NumberedSeries& a, const NumberedSeries& b) {
    if (a.number.has_value() != b.number.has_value()) return a.number.has_value();
    return a.number && *a.number < *b.number;
  });
  return out;
}

nlohmann::json series_json(const SeriesInfo& s, std::optional<long> number) {
  nlohmann::json affine = nlohmann::json::array();
  for (int r = 0; r < 4; ++r)
    affine.push_back({tidy(s.affine(r, 0)), tidy(s.affine(r, 1)), tidy(s.affine(r, 2)), tidy(s.affine(r, 3))});
  return {{"uid", s.uid ? nlohmann::json(*s.uid) : nlohmann::json(nullptr)},
          {"number", number ? nlohmann::json(*number) : nlohmann::json(nullptr)},
          {"study_uid", s.study_uid ? nlohmann::json(*s.study_uid) : nlohmann::json(nullptr)},
          {"monochrome1", s.invert_display},
          {"dims", {s.dims[0], s.dims[1], s.dims[2]}},
          {"spacing", {s.spacing.x, s.spacing.y, s.spacing.z}},
          {"affine", affine},
          {"modality", s.modality},
          {"description", s.description},
          {"type", to_string(s.type)},
          {"files", s.files},
          {"confidence", s.confidence},
          {"warnings", s.warnings},
          {"problems", s.problems}};
}

std::string series_uid_of_number(const std::vector<NumberedSeries>& list, long number) {
  std::vector<std::string> uids;
  std::string there;
  for (const NumberedSeries& n : list) {
    if (n.number && *n.number == number && n.info.uid) uids.push_back(*n.info.uid);
    if (n.number) there += (there.empty() ? "" : ", ") + std::to_string(*n.number);
  }
  if (uids.size() == 1) return uids[0];
  if (uids.empty())
    throw std::invalid_argument("series.number: no series numbered " + std::to_string(number) +
                                " (SeriesNumbers here: " + (there.empty() ? "none" : there) + ")");
  throw std::invalid_argument("series.number: " + std::to_string(uids.size()) + " series are numbered " +
                              std::to_string(number) + "; choose one by UID (" + uids[0] + ", " + uids[1] + ")");
}

bool is_series_number(const std::string& text) {
  return !text.empty() && text.size() <= 9 && text.find_first_not_of("0123456789") == std::string::npos;
}

}  // namespace isocast
