#include "tests/dicom/dicom_edit.h"

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dctk.h>

#include <algorithm>
#include <stdexcept>

namespace isocast::testing {

std::vector<std::filesystem::path> copy_series(const std::filesystem::path& src, const std::filesystem::path& dst) {
  std::vector<std::pair<double, std::filesystem::path>> out;
  for (const auto& e : std::filesystem::directory_iterator(src)) {
    if (!e.is_regular_file()) continue;
    const auto to = dst / e.path().filename();
    std::filesystem::copy_file(e.path(), to, std::filesystem::copy_options::overwrite_existing);
    DcmFileFormat ff;
    Float64 z = 0;
    if (!ff.loadFile(to.c_str()).good() || !ff.getDataset()->findAndGetFloat64(DCM_ImagePositionPatient, z, 2).good())
      throw std::runtime_error("copy_series: no ImagePositionPatient in " + to.string());
    out.emplace_back(z, to);
  }
  std::sort(out.begin(), out.end());
  std::vector<std::filesystem::path> paths;
  for (auto& [z, p] : out) paths.push_back(p);
  return paths;
}

void edit_dicom(const std::filesystem::path& file, const std::function<void(DcmDataset&)>& change) {
  DcmFileFormat ff;
  if (!ff.loadFile(file.c_str()).good()) throw std::runtime_error("edit_dicom: cannot read " + file.string());
  ff.getDataset()->loadAllDataIntoMemory();
  change(*ff.getDataset());
  const OFCondition c = ff.saveFile(file.c_str(), EXS_Unknown);
  if (!c.good()) throw std::runtime_error("edit_dicom: cannot write " + file.string() + ": " + c.text());
}

}  // namespace isocast::testing
