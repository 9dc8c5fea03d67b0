# The delivery files (Dockerfile, README, .ci/run, scripts/) checked on their text.
isocast_test(test_delivery
  SOURCES delivery_checks.cpp delivery_test.cpp
  LIBS nlohmann_json::nlohmann_json
  TIMEOUT 60)
