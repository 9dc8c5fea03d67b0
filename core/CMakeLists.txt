# isocast_core: the types every library shares - the Volume, geometry,
# progress and the 8-bit image - with no third-party dependencies.
add_library(isocast_core STATIC volume.cpp geometry.cpp progress.cpp image.cpp memory_policy.cpp simd.cpp)
target_include_directories(isocast_core PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_features(isocast_core PUBLIC cxx_std_20)
