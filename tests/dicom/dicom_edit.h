// Test helpers: copy a real series to a scratch folder and alter its files
// with DCMTK, to make the broken inputs the loader must refuse.
#pragma once

#include <filesystem>
#include <functional>
#include <vector>

class DcmDataset;

namespace isocast::testing {

// Copies every regular file of src into dst; returns the copies ordered by
// their position along z (ImagePositionPatient[2]).
std::vector<std::filesystem::path> copy_series(const std::filesystem::path& src, const std::filesystem::path& dst);

// Loads a DICOM file, applies `change`, saves it back in its own transfer syntax.
void edit_dicom(const std::filesystem::path& file, const std::function<void(DcmDataset&)>& change);

}  // namespace isocast::testing
