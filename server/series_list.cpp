#include "server/series_list.h"

#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <stdexcept>
#include <system_error>

#include "io/dicom_file.h"
#include "io/error.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

// Every regular file under a folder (not following folder links), or the file itself.
std::vector<fs::path> files_under(const fs::path& path) {
  std::vector<fs::path> out;
  std::error_code ec;
  if (!fs::is_directory(path, ec)) return {path};
  for (fs::recursive_directory_iterator it(path, fs::directory_options::skip_permission_denied, ec), end;
       !ec && it != end; it.increment(ec))
    if (it->is_regular_file(ec)) out.push_back(it->path());
  return out;
}

// SeriesInstanceUID -> the SeriesNumbers of its readable instances.
std::map<std::string, std::set<long>> numbers_by_uid(const fs::path& path, const InputRoot* root) {
  const std::vector<fs::path> files = files_under(path);
  std::vector<std::optional<std::pair<std::string, long>>> found(files.size());
  dicom::initialise_dcmtk();
  tbb::parallel_for(std::size_t{0}, files.size(), [&](std::size_t i) {
    try {
      const auto h = dicom::read_header(files[i], root);
      if (h && h->problem.empty() && !h->series_uid.empty()) found[i] = {h->series_uid, h->series_number};
    } catch (const std::exception&) {
      // Outside the root, a FIFO, vanished: describe() reports such files.
    }
  });
  std::map<std::string, std::set<long>> out;
  for (const auto& f : found)
    if (f) out[f->first].insert(f->second);
  return out;
}

// Negative zeros print as 0.
double tidy(double x) { return x == 0 ? 0.0 : x; }

}  // namespace

std::vector<NumberedSeries> list_series(const fs::path& path, const LoadOptions& options) {
  std::vector<NumberedSeries> out;
  for (SeriesInfo& s : describe(path, options)) out.push_back({std::move(s), std::nullopt});
  if (detect_format(path) != Format::Dicom) return out;
  const auto numbers = numbers_by_uid(path, options.root);
  for (NumberedSeries& n : out) {
    if (!n.info.uid) continue;
    const std::string base = n.info.uid->substr(0, n.info.uid->find('#'));
    const auto it = numbers.find(base);
    if (it != numbers.end() && it->second.size() == 1) n.number = *it->second.begin();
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
