cmake_minimum_required(VERSION 3.25)
project(isocast VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

option(ISOCAST_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(ISOCAST_TSAN "Build with ThreadSanitizer (scripts/tsan.sh)" OFF)
option(ISOCAST_TESTS "Build the GoogleTest suite" ON)
option(ISOCAST_BENCH "Build the benchmarks" ON)
option(ISOCAST_FUZZ "Build the libFuzzer harnesses in fuzz/ (clang only)" OFF)

add_compile_options(-Wall -Wextra)
# GCC 12 reports -Wrestrict for `"literal" + std::string&&` inside libstdc++
# itself at -O2 (GCC bug 105329, a false positive fixed in GCC 13).
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
  add_compile_options(-Wno-restrict)
endif()
if(ISOCAST_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
if(ISOCAST_FUZZ)
  # Every project library gets coverage instrumentation and ASan + UBSan;
  # only the harnesses link libFuzzer's main (fuzz/CMakeLists.txt).
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "ISOCAST_FUZZ needs clang (CC=clang CXX=clang++)")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
# ThreadSanitizer cannot be combined with AddressSanitizer in one build.
if(ISOCAST_TSAN)
  if(ISOCAST_SANITIZE)
    message(FATAL_ERROR "ISOCAST_TSAN and ISOCAST_SANITIZE exclude each other: use two build folders")
  endif()
  add_compile_options(-fsanitize=thread -fno-omit-frame-pointer)
  add_link_options(-fsanitize=thread)
endif()

# The real scanner data the tests read (never copied into the repo).
set(ISOCAST_REAL_DATA "${CMAKE_SOURCE_DIR}/../shared/data/real" CACHE PATH
    "Folder of real scanner data used by the tests")

include(cmake/Dependencies.cmake)

add_subdirectory(core)
add_subdirectory(io)
add_subdirectory(render)
add_subdirectory(samples)
add_subdirectory(server)
add_subdirectory(cli)
if(ISOCAST_BENCH)
  add_subdirectory(bench)
endif()
if(ISOCAST_FUZZ)
  add_subdirectory(fuzz)
endif()
if(ISOCAST_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
