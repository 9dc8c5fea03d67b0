# The service probed as a hostile client (issue 12): raw sockets on loopback
# against an in-process server, and `isocast serve` for the token checks
# (the child-process helpers of tests/server_faults).
isocast_test(test_hostile_http
  SOURCES hostile_http_test.cpp ../server_faults/fault_util.cpp
  LIBS isocast_server isocast_render isocast_samples isocast_io PkgConfig::HTTPLIB
       nlohmann_json::nlohmann_json ZLIB::ZLIB Threads::Threads
  TIMEOUT 300)
add_dependencies(test_hostile_http isocast)
