isocast_test(test_scenes
  SOURCES tables_test.cpp composite_test.cpp
  LIBS isocast_render)

# The CLI end to end (links OpenImageIO to read the images back).
isocast_test(test_scenes_cli
  SOURCES cli_composite_test.cpp
  LIBS isocast_render isocast_io isocast_image nlohmann_json::nlohmann_json)
add_dependencies(test_scenes_cli isocast)
