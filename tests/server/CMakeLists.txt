isocast_test(test_server
  SOURCES server_test.cpp
  LIBS isocast_server isocast_render isocast_samples isocast_io isocast_image
       PkgConfig::HTTPLIB nlohmann_json::nlohmann_json Threads::Threads
  TIMEOUT 600)
