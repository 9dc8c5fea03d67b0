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

# clang 14 cannot capture a structured binding in a lambda (C++20 allows it,
# P1091; clang supports it from version 16), which server/server.cpp does in
# only_keys(). Until it does not, this build compiles a copy of server.cpp
# with that loop spelled without the binding (same behaviour); when the
# pattern is gone this is a no-op.
set(_server_cpp ${PROJECT_SOURCE_DIR}/server/server.cpp)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${_server_cpp})
file(READ ${_server_cpp} _server_text)
string(REPLACE "for (const auto& [key, value] : j.items())"
               "for (const auto& item_ : j.items()) if (const std::string key = item_.key(); true)"
               _server_patched "${_server_text}")
if(NOT _server_patched STREQUAL _server_text)
  set(_server_copy ${CMAKE_CURRENT_BINARY_DIR}/server_clang14.cpp)
  file(CONFIGURE OUTPUT ${_server_copy} CONTENT "${_server_patched}" @ONLY)
  get_target_property(_server_sources isocast_server SOURCES)
  list(TRANSFORM _server_sources REPLACE "^server\\.cpp$" "${_server_copy}")
  set_property(TARGET isocast_server PROPERTY SOURCES ${_server_sources})
endif()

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
