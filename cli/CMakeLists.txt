# The `isocast` executable: every cli/cmd_*.cpp registers one sub-command.
file(GLOB ISOCAST_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(isocast ${ISOCAST_CLI_SOURCES})
target_link_libraries(isocast PRIVATE isocast_server isocast_io isocast_render isocast_samples isocast_image
  CLI11::CLI11 nlohmann_json::nlohmann_json TBB::tbb Threads::Threads)
# The ThreadSanitizer build holds oneTBB to one thread in the binary the
# service tests start as a child process, as in the test binaries
# (tests/common/tsan_serial_tbb.cpp says why).
if(ISOCAST_TSAN)
  target_sources(isocast PRIVATE ${PROJECT_SOURCE_DIR}/tests/common/tsan_serial_tbb.cpp)
endif()
