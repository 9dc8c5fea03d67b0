isocast_test(test_server
  SOURCES server_test.cpp dicomweb_test.cpp series_test.cpp frames_test.cpp openapi_test.cpp metrics_test.cpp route_alias_test.cpp front_test.cpp value_test.cpp
          pipeline_service_test.cpp volume_budget_test.cpp
  LIBS isocast_server isocast_render isocast_samples isocast_io isocast_image
       PkgConfig::HTTPLIB PkgConfig::TURBOJPEG nlohmann_json::nlohmann_json Threads::Threads
  TIMEOUT 600)
# front_test.cpp checks GET /v1/health's version.
target_compile_definitions(test_server PRIVATE ISOCAST_VERSION="${PROJECT_VERSION}")
# series_test.cpp runs the isocast executable (--series, --volume-index).
add_dependencies(test_server isocast)

# Needs Debian's orthanc (scripts/setup.sh); starts it on loopback.
isocast_test(test_server_orthanc
  SOURCES orthanc_test.cpp
  LIBS isocast_server isocast_samples isocast_io PkgConfig::HTTPLIB nlohmann_json::nlohmann_json
  TIMEOUT 300)
