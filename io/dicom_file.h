// One DICOM file as the series loader sees it: the header fields read in
// the scan pass (no pixel data), and the decoding of its frames.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "io/file_access.h"
#include "core/geometry.h"
#include "core/volume.h"

namespace isocast::dicom {

// Geometry and rescale of one frame (a classic file has one frame; an
// enhanced multi-frame file one per item of its functional groups).
struct FrameInfo {
  std::optional<Vec3> position;                 // ImagePositionPatient
  std::optional<std::array<double, 6>> orientation;  // ImageOrientationPatient
  std::optional<std::array<double, 2>> pixel_spacing;  // PixelSpacing (row, column)
  std::optional<double> slice_thickness;
  std::optional<double> spacing_between_slices;
  double slope = 1.0;
  double intercept = 0.0;
  std::string frame_type;  // ImageType (classic) or FrameType (enhanced)
  std::int64_t temporal_index = 0;  // TemporalPositionIndex, 0 when absent
  std::optional<Window> window;
};

struct FileInfo {
  std::filesystem::path path;
  const InputRoot* root = nullptr;  // where path must resolve when decoded (null: anywhere)
  FileIdentity identity;            // of the file whose header was read
  std::string problem;  // non-empty: the file is broken (names the file's tag)
  std::string sop_class_uid;
  std::string sop_instance_uid;  // SOPInstanceUID: two files with one are one instance
  std::string series_uid;
  std::string study_uid;  // StudyInstanceUID
  std::string modality;
  std::string description;
  std::string transfer_syntax;
  std::string photometric;
  std::string image_type;
  long series_number = 0;
  bool has_series_number = false;
  long instance_number = 0;
  bool has_instance_number = false;
  std::uint16_t rows = 0, columns = 0;
  std::uint16_t bits_allocated = 0, bits_stored = 0, high_bit = 0;
  std::uint16_t pixel_representation = 0;
  std::uint16_t samples_per_pixel = 1;
  std::int64_t frames = 1;
  bool enhanced = false;  // geometry from functional groups
  bool mosaic = false;    // Siemens mosaic (ImageType contains MOSAIC)
  // An un-tiled mosaic: rows/columns/frames describe the tiles, these the
  // stored image (tiles_per_row x tiles_per_row tiles, row by row).
  std::uint16_t stored_rows = 0, stored_columns = 0;
  int tiles_per_row = 0;
  std::vector<std::string> notes;  // warnings about this file
  std::optional<double> gantry_tilt;
  std::vector<FrameInfo> frame;  // one per frame
  // Native little-endian pixel data (not deflated): where its value lies
  // in the file, as the structure pre-scan found it. decode_frames then
  // reads the frames with pread from the re-opened (identical) file
  // instead of parsing it again with DCMTK. Length 0: decoded through DCMTK.
  std::uint64_t pixel_offset = 0, pixel_length = 0;
};

// Reads the header of one file (pixel data left on disk). Returns nullopt
// when the file is not a DICOM image (not DICOM, DICOMDIR, a structure set
// ...) or no longer exists; a DICOM file that cannot be read comes back
// with `problem` set. With a root, path must resolve inside it (IoError
// otherwise, as for FIFOs and devices).
std::optional<FileInfo> read_header(const std::filesystem::path& path, const InputRoot* root = nullptr);

// Walks the file's element headers without DCMTK (which recurses into
// nested sequences without limit) and returns what makes it unreadable, or
// "" when its structure is sound: sequences nested more than 64 deep, a
// Value Length beyond the end of the file or of its item, an undefined
// length with no delimiter before the end of the file, bytes that are not
// DICOM element headers. read_header and decode_frames call it first.
std::string check_structure(const std::filesystem::path& path);

// True when `xfer` (a transfer syntax UID) can be decoded; `name` gets its name.
bool can_decode(const std::string& xfer, std::string* name);

// Decodes the requested frames of a file to stored values (after masking
// to BitsStored and sign extension, before rescale). `sink(n, values)` is
// called once per requested frame, in the order requested, with
// rows * columns values. Throws IoError naming the file and tag. The file
// is opened again (inside file.root) and must be the one whose header was
// read, unchanged (file.identity), else IoError: changed during the load.
void decode_frames(const FileInfo& file, std::span<const std::int64_t> frames,
                   const std::function<void(std::size_t, std::span<const std::int32_t>)>& sink);

// Registers DCMTK's decoders and checks the data dictionary, once.
void initialise_dcmtk();

}  // namespace isocast::dicom
