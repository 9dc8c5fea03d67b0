# The `isocast` executable: every cli/cmd_*.cpp registers one sub-command.
file(GLOB ISOCAST_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(isocast ${ISOCAST_CLI_SOURCES})
target_link_libraries(isocast PRIVATE isocast_server isocast_io isocast_render isocast_samples isocast_image
  CLI11::CLI11 nlohmann_json::nlohmann_json TBB::tbb Threads::Threads)
