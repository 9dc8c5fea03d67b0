// DICOM series (classic and enhanced multi-frame) through DCMTK.
//
// Scan: every regular file under a folder (recursive) is read up to its
// pixel data; non-DICOM files, DICOMDIR and non-image objects (structure
// sets, ...) are ignored. Frames are grouped by SeriesInstanceUID and a
// series is split where SeriesNumber, Rows, Columns, orientation, pixel
// spacing or image type (ImageType values 1-3; an enhanced frame's whole
// FrameType) differ. The largest part keeps the UID as its SeriesInfo::uid,
// the others are listed as "UID#2", "UID#3", ...; LoadOptions::series_uid
// takes either form (a plain UID names its largest part).
//
// Layout (CONVENTIONS.md): slices sorted by dot(IPP, X x Y); the affine's
// column 2 is (IPP[last] - IPP[first]) / (n - 1), so gantry tilt is a shear
// (reported as a warning, never resampled). Checks, each a problem that
// load_dicom refuses, naming files and tags:
// - ImageOrientationPatient rows unit length and orthogonal within 1e-4;
// - positions repeated a different number of times (duplicates); a regular
//   repetition is a time series: volume_index picks the time point (0 and
//   a warning by default);
// - every slice within max(0.01 mm, 1 % of the step) of the uniform stack
//   through the first and last: otherwise "missing slice" (a gap of about a
//   whole multiple of the median step) or "non-uniform slice spacing";
//   allow_nonuniform loads it anyway with the deviation as a warning;
// - transfer syntaxes other than the native ones, JPEG (baseline, extended,
//   lossless), JPEG-LS, RLE (DCMTK's codecs) and JPEG 2000 (OpenJPEG).
// Without IPP/IOP on every frame the order is InstanceNumber then frame
// number, with confidence "low". Siemens mosaics are un-tiled from the CSA
// header. Samples are stored * RescaleSlope + RescaleIntercept per frame
// (int16 when all exact, else float32); MONOCHROME1 sets invert_display.
// Headers and pixels are read in parallel (TBB); the result does not depend
// on the thread count.
#pragma once

#include <filesystem>
#include <vector>

#include "io/load_options.h"

namespace isocast {

// path: a folder (scanned recursively) or a single DICOM file. Lists every
// series found with its warnings and problems; throws IoError only when the
// path cannot be scanned (or a single file is not a DICOM image). DICOM
// files too broken to tell their series ("path: problem") are a problem of
// every series listed and, with `unreadable`, also listed there: a folder
// of such files alone has no series.
std::vector<SeriesInfo> describe_dicom(const std::filesystem::path& path, const LoadOptions& options,
                                       std::vector<std::string>* unreadable = nullptr);

// Loads options.series_uid, or the only series; throws IoError naming the
// file and tag (or the series' problems) and never returns a partial Volume.
Volume load_dicom(const std::filesystem::path& path, const LoadOptions& options);

}  // namespace isocast
