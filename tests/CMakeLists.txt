# Each subfolder of tests/ holds the tests of one unit and its own
# CMakeLists.txt, which calls isocast_test().
include(GoogleTest)

add_library(isocast_testing STATIC common/testing.cpp)
target_include_directories(isocast_testing PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(isocast_testing PUBLIC isocast_core GTest::gtest)
target_compile_definitions(isocast_testing PUBLIC
  ISOCAST_REAL_DATA_DIR="${ISOCAST_REAL_DATA}"
  ISOCAST_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  ISOCAST_BINARY_DIR="${PROJECT_BINARY_DIR}")

# isocast_test(NAME SOURCES a.cpp b.cpp LIBS lib1 lib2 [TIMEOUT s])
# One CTest entry per test binary: binaries linked to OpenImageIO pay
# ~0.4 s per process start, so tests are not discovered one by one.
function(isocast_test name)
  cmake_parse_arguments(T "" "TIMEOUT" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE isocast_testing GTest::gtest_main ${T_LIBS})
  if(ISOCAST_TSAN)
    target_sources(${name} PRIVATE ${PROJECT_SOURCE_DIR}/tests/common/tsan_serial_tbb.cpp)
  endif()
  # Shuffled (with a fixed seed, so a failure reproduces): no test may
  # depend on running after another.
  add_test(NAME ${name} COMMAND ${name} --gtest_brief=1 --gtest_shuffle --gtest_random_seed=1
           WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 900)
  endif()
  # A binary whose tests skipped and none failed exits 77 (tests/common:
  # ISOCAST_REQUIRE), shown as Skipped in ctest's summary, not as Passed;
  # a failure still fails it. Each binary has a
  # temporary folder of its own, so the temporary folders one binary makes
  # (the service's, Orthanc's) are never counted by another under ctest -j.
  set(_tmp ${CMAKE_CURRENT_BINARY_DIR}/tmp-${name})
  file(MAKE_DIRECTORY ${_tmp})
  set_tests_properties(${name} PROPERTIES TIMEOUT ${T_TIMEOUT}
                       SKIP_RETURN_CODE 77
                       ENVIRONMENT "TMPDIR=${_tmp}")
endfunction()

file(GLOB _test_dirs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*/CMakeLists.txt)
foreach(_f ${_test_dirs})
  get_filename_component(_d ${_f} DIRECTORY)
  add_subdirectory(${_d})
endforeach()
