# isocast_io: the loaders and writers (NIfTI, NRRD, DICOM).
file(GLOB ISOCAST_IO_SOURCES CONFIGURE_DEPENDS
  ${CMAKE_CURRENT_SOURCE_DIR}/file_access.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/load*.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/nifti*.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/nrrd*.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/dicom*.cpp)
add_library(isocast_io STATIC ${ISOCAST_IO_SOURCES})
target_link_libraries(isocast_io PUBLIC isocast_core
  PRIVATE nifti2 ZLIB::ZLIB PkgConfig::LIBDEFLATE DCMTK::dcmdata DCMTK::dcmimgle DCMTK::dcmjpeg DCMTK::dcmjpls
          PkgConfig::OPENJPEG TBB::tbb Threads::Threads)

# isocast_image: PNG / EXR encoding through OpenImageIO. Kept apart because
# OpenImageIO costs ~0.4 s and 130 MB at process start.
add_library(isocast_image STATIC image_io.cpp)
target_link_libraries(isocast_image PUBLIC isocast_core PRIVATE OpenImageIO::OpenImageIO)
