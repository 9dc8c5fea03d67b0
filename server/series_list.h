// The series a file or folder holds, as `isocast info --json` and
// GET /v1/series list them: io's describe() ordered by each DICOM series'
// SeriesNumber (0020,0011, SeriesInfo::series_number), and the choice of a
// series by UID or by number.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "io/load.h"

namespace isocast {

struct NumberedSeries {
  SeriesInfo info;
  // info.series_number: the SeriesNumber of the series' instances (io
  // splits a UID whose instances disagree into "UID#2" parts, each with
  // its own); null when not DICOM or absent.
  std::optional<long> number;
};

// describe(path, options) with SeriesNumbers, ordered by number (series
// without one last, in describe's order). Headers are read under
// options.root when set; `unreadable` as describe()'s.
std::vector<NumberedSeries> list_series(const std::filesystem::path& path, const LoadOptions& options,
                                        std::vector<std::string>* unreadable = nullptr);

// The entry of one series: uid, number, study_uid, monochrome1, dims, spacing, affine, modality,
// description, type, files, confidence, warnings, problems.
nlohmann::json series_json(const SeriesInfo& s, std::optional<long> number);

// The UID of the series numbered `number` in `list`; std::invalid_argument
// "series.number: ..." naming the numbers there are when none or several
// have it.
std::string series_uid_of_number(const std::vector<NumberedSeries>& list, long number);

// True when `text` is a SeriesNumber (1 to 9 decimal digits) rather than a
// UID (which has dots): `--series 201`.
bool is_series_number(const std::string& text);

}  // namespace isocast
