#include "io/load.h"

#include <algorithm>
#include <cctype>
#include <fstream>

#include "io/dicom.h"
#include "io/error.h"
#include "io/load_identity.h"
#include "io/file_access.h"
#include "io/nifti.h"
#include "io/nrrd.h"

namespace isocast {
namespace {

std::string lower_name(const std::filesystem::path& p) {
  std::string s = p.filename().string();
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

}  // namespace

void note_read(const LoadOptions& options, const std::filesystem::path& path) {
  if (options.read_log) options.read_log->opened(path);
}

void reserve_samples(const LoadOptions& options, const std::array<std::int64_t, 3>& dims, SampleType type) {
  std::uint64_t n = type == SampleType::Int16 ? sizeof(std::int16_t) : sizeof(float);
  for (std::int64_t d : dims) n *= static_cast<std::uint64_t>(std::max<std::int64_t>(d, 0));
  report_reserve(options.progress, n);
}

Format detect_format(const std::filesystem::path& path) {
  namespace fs = std::filesystem;
  if (fs::is_directory(path)) return Format::Dicom;
  const std::string n = lower_name(path);
  if (ends_with(n, ".nii") || ends_with(n, ".nii.gz") || ends_with(n, ".hdr") ||
      ends_with(n, ".img") || ends_with(n, ".hdr.gz") || ends_with(n, ".img.gz"))
    return Format::Nifti;
  if (ends_with(n, ".nrrd") || ends_with(n, ".nhdr")) return Format::Nrrd;
  // A DICOM Part 10 file has "DICM" at offset 128; older files may not, so
  // anything else that is a regular file is tried as DICOM.
  if (fs::is_regular_file(path)) return Format::Dicom;
  return Format::Unknown;
}

namespace {

// The format of an opened input: a folder is a DICOM series, a file goes by
// its name (detect_format), and any other regular file is tried as DICOM.
Format format_of(const std::filesystem::path& path, const LoadOptions& options) {
  // Refuses what does not exist, FIFOs, devices and paths leading out of the root.
  const InputFile input = open_input(path, options.root, InputKind::FileOrFolder);
  if (input.is_folder()) return Format::Dicom;
  const Format f = detect_format(path);
  return f == Format::Unknown ? Format::Dicom : f;
}

}  // namespace

Volume load_volume(const std::filesystem::path& path, const LoadOptions& options) {
  switch (format_of(path, options)) {
    case Format::Nifti: return load_nifti(path, options);
    case Format::Nrrd: return load_nrrd(path, options);
    case Format::Dicom: return load_dicom(path, options);
    case Format::Unknown: break;
  }
  throw IoError(path.string(), "not a NIfTI, NRRD or DICOM file, nor a folder");
}

std::vector<SeriesInfo> describe(const std::filesystem::path& path, const LoadOptions& options,
                                 std::vector<std::string>* unreadable) {
  switch (format_of(path, options)) {
    case Format::Nifti: return {describe_nifti(path, options)};  // the headers only
    case Format::Nrrd: return {describe_nrrd(path, options)};
    case Format::Dicom: return describe_dicom(path, options, unreadable);
    case Format::Unknown: break;
  }
  throw IoError(path.string(), "not a NIfTI, NRRD or DICOM file, nor a folder");
}

void save_volume(const Volume& volume, const std::filesystem::path& path) {
  const std::string n = lower_name(path);
  if (ends_with(n, ".nii") || ends_with(n, ".nii.gz")) return save_nifti(volume, path);
  if (ends_with(n, ".nrrd")) return save_nrrd(volume, path);
  throw IoError(path.string(), "output must end in .nii, .nii.gz or .nrrd");
}

}  // namespace isocast
