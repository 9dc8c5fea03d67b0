# The service under load and faults: in-process (server/server.h) and as an
# `isocast serve` child process, driven over loopback with cpp-httplib.
isocast_test(test_server_faults
  SOURCES fault_util.cpp load_test.cpp series_fault_test.cpp sigterm_test.cpp confinement_test.cpp
          load_pool_test.cpp
  LIBS isocast_server isocast_samples isocast_io PkgConfig::HTTPLIB nlohmann_json::nlohmann_json
       Threads::Threads
  TIMEOUT 600)
# The SIGTERM tests run the isocast executable.
add_dependencies(test_server_faults isocast)

# Identity by content (issue 18): sources replaced on disk after a load.
isocast_test(test_server_identity
  SOURCES fault_util.cpp identity_test.cpp
  LIBS isocast_server isocast_samples isocast_io PkgConfig::HTTPLIB nlohmann_json::nlohmann_json
       Threads::Threads
  TIMEOUT 300)
