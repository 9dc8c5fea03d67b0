// The DICOM attributes the series loader reads, in one constexpr table.
// Errors name a tag as "Name (gggg,eeee)" through describe_tag().
#pragma once

#include <array>
#include <cstdint>
#include <cstdio>
#include <string>
#include <string_view>

namespace isocast::dicom {

enum class Tag : std::uint8_t {
  MediaStorageSOPClassUID,
  TransferSyntaxUID,
  SpecificCharacterSet,
  ImageType,
  SOPClassUID,
  SOPInstanceUID,
  Modality,
  SeriesDescription,
  FrameType,
  SliceThickness,
  SpacingBetweenSlices,
  GantryDetectorTilt,
  MRImageFrameTypeSequence,
  CTImageFrameTypeSequence,
  StudyInstanceUID,
  SeriesInstanceUID,
  SeriesNumber,
  AcquisitionNumber,
  InstanceNumber,
  ImagePositionPatient,
  ImageOrientationPatient,
  FrameContentSequence,
  PlanePositionSequence,
  PlaneOrientationSequence,
  TemporalPositionIndex,
  SamplesPerPixel,
  PhotometricInterpretation,
  NumberOfFrames,
  Rows,
  Columns,
  PixelSpacing,
  BitsAllocated,
  BitsStored,
  HighBit,
  PixelRepresentation,
  WindowCenter,
  WindowWidth,
  RescaleIntercept,
  RescaleSlope,
  PixelMeasuresSequence,
  FrameVOILUTSequence,
  PixelValueTransformationSequence,
  SharedFunctionalGroupsSequence,
  PerFrameFunctionalGroupsSequence,
  CsaImageHeaderInfo,
  PixelData,
  Count_
};

struct TagSpec {
  Tag tag;
  std::uint16_t group;
  std::uint16_t element;
  std::string_view name;
};

inline constexpr std::array<TagSpec, static_cast<std::size_t>(Tag::Count_)> kTags{{
    {Tag::MediaStorageSOPClassUID, 0x0002, 0x0002, "MediaStorageSOPClassUID"},
    {Tag::TransferSyntaxUID, 0x0002, 0x0010, "TransferSyntaxUID"},
    {Tag::SpecificCharacterSet, 0x0008, 0x0005, "SpecificCharacterSet"},
    {Tag::ImageType, 0x0008, 0x0008, "ImageType"},
    {Tag::SOPClassUID, 0x0008, 0x0016, "SOPClassUID"},
    {Tag::SOPInstanceUID, 0x0008, 0x0018, "SOPInstanceUID"},
    {Tag::Modality, 0x0008, 0x0060, "Modality"},
    {Tag::SeriesDescription, 0x0008, 0x103E, "SeriesDescription"},
    {Tag::FrameType, 0x0008, 0x9007, "FrameType"},
    {Tag::SliceThickness, 0x0018, 0x0050, "SliceThickness"},
    {Tag::SpacingBetweenSlices, 0x0018, 0x0088, "SpacingBetweenSlices"},
    {Tag::GantryDetectorTilt, 0x0018, 0x1120, "GantryDetectorTilt"},
    {Tag::MRImageFrameTypeSequence, 0x0018, 0x9226, "MRImageFrameTypeSequence"},
    {Tag::CTImageFrameTypeSequence, 0x0018, 0x9329, "CTImageFrameTypeSequence"},
    {Tag::StudyInstanceUID, 0x0020, 0x000D, "StudyInstanceUID"},
    {Tag::SeriesInstanceUID, 0x0020, 0x000E, "SeriesInstanceUID"},
    {Tag::SeriesNumber, 0x0020, 0x0011, "SeriesNumber"},
    {Tag::AcquisitionNumber, 0x0020, 0x0012, "AcquisitionNumber"},
    {Tag::InstanceNumber, 0x0020, 0x0013, "InstanceNumber"},
    {Tag::ImagePositionPatient, 0x0020, 0x0032, "ImagePositionPatient"},
    {Tag::ImageOrientationPatient, 0x0020, 0x0037, "ImageOrientationPatient"},
    {Tag::FrameContentSequence, 0x0020, 0x9111, "FrameContentSequence"},
    {Tag::PlanePositionSequence, 0x0020, 0x9113, "PlanePositionSequence"},
    {Tag::PlaneOrientationSequence, 0x0020, 0x9116, "PlaneOrientationSequence"},
    {Tag::TemporalPositionIndex, 0x0020, 0x9128, "TemporalPositionIndex"},
    {Tag::SamplesPerPixel, 0x0028, 0x0002, "SamplesPerPixel"},
    {Tag::PhotometricInterpretation, 0x0028, 0x0004, "PhotometricInterpretation"},
    {Tag::NumberOfFrames, 0x0028, 0x0008, "NumberOfFrames"},
    {Tag::Rows, 0x0028, 0x0010, "Rows"},
    {Tag::Columns, 0x0028, 0x0011, "Columns"},
    {Tag::PixelSpacing, 0x0028, 0x0030, "PixelSpacing"},
    {Tag::BitsAllocated, 0x0028, 0x0100, "BitsAllocated"},
    {Tag::BitsStored, 0x0028, 0x0101, "BitsStored"},
    {Tag::HighBit, 0x0028, 0x0102, "HighBit"},
    {Tag::PixelRepresentation, 0x0028, 0x0103, "PixelRepresentation"},
    {Tag::WindowCenter, 0x0028, 0x1050, "WindowCenter"},
    {Tag::WindowWidth, 0x0028, 0x1051, "WindowWidth"},
    {Tag::RescaleIntercept, 0x0028, 0x1052, "RescaleIntercept"},
    {Tag::RescaleSlope, 0x0028, 0x1053, "RescaleSlope"},
    {Tag::PixelMeasuresSequence, 0x0028, 0x9110, "PixelMeasuresSequence"},
    {Tag::FrameVOILUTSequence, 0x0028, 0x9132, "FrameVOILUTSequence"},
    {Tag::PixelValueTransformationSequence, 0x0028, 0x9145, "PixelValueTransformationSequence"},
    {Tag::SharedFunctionalGroupsSequence, 0x5200, 0x9229, "SharedFunctionalGroupsSequence"},
    {Tag::PerFrameFunctionalGroupsSequence, 0x5200, 0x9230, "PerFrameFunctionalGroupsSequence"},
    {Tag::CsaImageHeaderInfo, 0x0029, 0x1010, "CSAImageHeaderInfo"},  // Siemens private
    {Tag::PixelData, 0x7FE0, 0x0010, "PixelData"},
}};

// The table is indexed by the enum: check that every row sits at its place.
constexpr bool table_in_order() {
  for (std::size_t i = 0; i < kTags.size(); ++i)
    if (static_cast<std::size_t>(kTags[i].tag) != i) return false;
  return true;
}
static_assert(table_in_order(), "kTags rows must follow the order of enum Tag");

constexpr const TagSpec& spec(Tag t) { return kTags[static_cast<std::size_t>(t)]; }

// "Rows (0028,0010)", for error messages.
inline std::string describe_tag(Tag t) {
  const TagSpec& s = spec(t);
  char buf[16];
  std::snprintf(buf, sizeof buf, " (%04X,%04X)", s.group, s.element);
  return std::string(s.name) + buf;
}

}  // namespace isocast::dicom
