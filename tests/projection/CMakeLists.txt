isocast_test(test_projection
  SOURCES projection_test.cpp projection_json_test.cpp
  LIBS isocast_render isocast_samples)

# Real scans through the loaders (skipped without ../shared/data/real).
isocast_test(test_projection_real
  SOURCES projection_real_test.cpp
  LIBS isocast_render isocast_io)

# `isocast project` end to end (links OpenImageIO to read the images back).
isocast_test(test_projection_cli
  SOURCES cli_project_test.cpp
  LIBS isocast_render isocast_image isocast_io isocast_samples nlohmann_json::nlohmann_json)
add_dependencies(test_projection_cli isocast)
