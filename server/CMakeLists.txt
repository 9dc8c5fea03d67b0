# isocast_server: the HTTP rendering service (`isocast serve`), its caches and
# the web viewer, whose static files are embedded into the library at build
# time so the binary finds them wherever it runs.
file(GLOB ISOCAST_WEB_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/web/*)
set(ISOCAST_WEB_CPP ${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp)
string(REPLACE ";" "|" _web_files "${ISOCAST_WEB_FILES}")
add_custom_command(
  OUTPUT ${ISOCAST_WEB_CPP}
  COMMAND ${CMAKE_COMMAND} -DOUT=${ISOCAST_WEB_CPP} "-DFILES=${_web_files}"
          -P ${CMAKE_CURRENT_SOURCE_DIR}/embed_web.cmake
  DEPENDS ${ISOCAST_WEB_FILES} ${CMAKE_CURRENT_SOURCE_DIR}/embed_web.cmake
  COMMENT "Embedding the web viewer"
  VERBATIM)

add_library(isocast_server STATIC
  config.cpp paths.cpp volume_store.cpp render_queue.cpp connection.cpp http_guard.cpp route_alias.cpp orthanc.cpp dicomweb.cpp respond.cpp series_list.cpp frame_codec.cpp server.cpp
  routes_volumes.cpp routes_renders.cpp routes_shells.cpp routes_projections.cpp routes_metrics.cpp routes_studies.cpp openapi.cpp
  routes_front.cpp access_log.cpp cors.cpp
  ${ISOCAST_WEB_CPP})
# GET /v1/health answers the project's version.
set_source_files_properties(routes_front.cpp PROPERTIES COMPILE_DEFINITIONS ISOCAST_VERSION="${PROJECT_VERSION}")
find_package(spdlog CONFIG REQUIRED)
target_link_libraries(isocast_server PUBLIC isocast_core
  PRIVATE isocast_io isocast_render isocast_samples isocast_image
          PkgConfig::HTTPLIB PkgConfig::TURBOJPEG nlohmann_json::nlohmann_json TBB::tbb Threads::Threads spdlog::spdlog)

# A small load benchmark: requests/s and latency percentiles over loopback.
if(ISOCAST_BENCH)
  add_executable(server_bench bench/server_bench.cpp)
  target_link_libraries(server_bench PRIVATE isocast_server PkgConfig::HTTPLIB
    nlohmann_json::nlohmann_json Threads::Threads)
endif()
