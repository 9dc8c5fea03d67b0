# What a radiologist relies on, end to end (issue 18): laterality through
# every file convention, the CLI and the service; measurement through the
# service against closed forms; normals and depths on sheared grids.
isocast_test(test_safety
  SOURCES laterality.cpp laterality_test.cpp measurement_test.cpp interval_timeout_test.cpp service.cpp ${PROJECT_SOURCE_DIR}/tests/io/io_test_util.cpp
  LIBS isocast_server isocast_render isocast_samples isocast_io isocast_image
       PkgConfig::HTTPLIB nlohmann_json::nlohmann_json ZLIB::ZLIB Threads::Threads
  TIMEOUT 300)
# The CLI tests run the isocast executable.
add_dependencies(test_safety isocast)
