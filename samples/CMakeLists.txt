# isocast_samples: synthetic phantoms and their DICOM / NIfTI writers.
file(GLOB ISOCAST_SAMPLES_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(isocast_samples STATIC ${ISOCAST_SAMPLES_SOURCES})
target_link_libraries(isocast_samples PUBLIC isocast_core PRIVATE isocast_io DCMTK::dcmdata)
