# libFuzzer harnesses (ISOCAST_FUZZ=ON, clang). Each reads one input from
# libFuzzer and feeds it to the same entry points the product uses; the
# project libraries are built with -fsanitize=fuzzer-no-link,address,undefined
# (root CMakeLists.txt). scripts/fuzz.sh builds, seeds and runs them.
function(isocast_fuzzer name)
  cmake_parse_arguments(F "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${F_SOURCES} fuzz_util.cpp)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(${name} PRIVATE ${F_LIBS})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
endfunction()

isocast_fuzzer(fuzz_dicom SOURCES fuzz_dicom.cpp LIBS isocast_io)
isocast_fuzzer(fuzz_nifti SOURCES fuzz_nifti.cpp LIBS isocast_io)
isocast_fuzzer(fuzz_nrrd SOURCES fuzz_nrrd.cpp LIBS isocast_io)
isocast_fuzzer(fuzz_scene SOURCES fuzz_scene.cpp LIBS isocast_render)
isocast_fuzzer(fuzz_http SOURCES fuzz_http.cpp LIBS isocast_server isocast_io isocast_samples)

# The seed-corpus writer: phantoms as DICOM / NIfTI / NRRD, scenes, requests.
add_executable(fuzz_make_corpus make_corpus.cpp)
target_include_directories(fuzz_make_corpus PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(fuzz_make_corpus PRIVATE isocast_io isocast_samples isocast_render)

add_custom_target(fuzzers DEPENDS fuzz_dicom fuzz_nifti fuzz_nrrd fuzz_scene fuzz_http fuzz_make_corpus)
