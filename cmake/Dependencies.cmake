# Third-party libraries, all from Debian 12 packages (scripts/setup.sh).
find_package(PkgConfig REQUIRED)
find_package(Threads REQUIRED)
find_package(ZLIB REQUIRED)
find_package(nlohmann_json 3.11 REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(TBB CONFIG REQUIRED)
find_package(DCMTK CONFIG REQUIRED)
pkg_check_modules(OPENJPEG REQUIRED IMPORTED_TARGET libopenjp2)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
pkg_check_modules(TURBOJPEG REQUIRED IMPORTED_TARGET libturbojpeg)  # frames as JPEG (server/frame_codec.h)
# libdeflate: whole-buffer gzip inflation for .nii.gz (about twice zlib's speed).
pkg_check_modules(LIBDEFLATE REQUIRED IMPORTED_TARGET libdeflate)

# niftilib's NIFTIConfig.cmake points at libraries that do not exist on
# Debian (they live in the multiarch folder): make our own targets.
find_path(NIFTI2_INCLUDE_DIR nifti2_io.h PATH_SUFFIXES nifti REQUIRED)
find_library(NIFTI2_LIBRARY nifti2 REQUIRED)
find_library(ZNZ_LIBRARY znz REQUIRED)
add_library(nifti2 UNKNOWN IMPORTED)
set_target_properties(nifti2 PROPERTIES IMPORTED_LOCATION "${NIFTI2_LIBRARY}"
  INTERFACE_INCLUDE_DIRECTORIES "${NIFTI2_INCLUDE_DIR}"
  INTERFACE_LINK_LIBRARIES "${ZNZ_LIBRARY};ZLIB::ZLIB;m")

# OpenImageIO's target lists /usr/include/opencv4, present only with OpenCV.
find_package(OpenImageIO CONFIG REQUIRED)
get_target_property(_oiio_inc OpenImageIO::OpenImageIO INTERFACE_INCLUDE_DIRECTORIES)
if(_oiio_inc)
  list(FILTER _oiio_inc EXCLUDE REGEX "opencv4")
  set_target_properties(OpenImageIO::OpenImageIO PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_oiio_inc}")
endif()

if(ISOCAST_TESTS)
  find_package(GTest REQUIRED)
endif()
if(ISOCAST_BENCH)
  find_package(benchmark REQUIRED)
endif()
