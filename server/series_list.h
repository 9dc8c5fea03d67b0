// The series a file or folder holds, as `isocast info --json` and
// GET /v1/series list them: io's describe() plus each DICOM series'
// SeriesNumber (0020,0011), ordered by it, and the choice of a series by
// UID or by number.
//
// io/load.h SeriesInfo has no SeriesNumber yet, so it is read here from the
// headers (io/dicom_file.h read_header, pixel data left on disk): a second
// header pass. Once SeriesInfo carries it, number_series() only sorts.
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
  // The SeriesNumber shared by every instance of the series' UID; null
  // when not DICOM, or when instances of the UID disagree (a UID split into
  // "UID#2" parts by SeriesNumber: which part has which is io's to say).
  std::optional<long> number;
};

// describe(path, options) with SeriesNumbers, ordered by number (series
// without one last, in describe's order). Headers are read under
// options.root when set.
std::vector<NumberedSeries> list_series(const std::filesystem::path& path, const LoadOptions& options);

// The entry of one series: uid, number, dims, spacing, affine, modality,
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
