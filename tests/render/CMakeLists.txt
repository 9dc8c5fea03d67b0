isocast_test(test_render
  SOURCES linear_field_test.cpp cubic_roots_test.cpp extremes_test.cpp renderer_test.cpp scene_json_test.cpp pipeline_test.cpp layer_merge_test.cpp int16_grid_test.cpp
  LIBS isocast_render)

# The CLI end to end (links OpenImageIO to read the images back).
isocast_test(test_render_cli
  SOURCES cli_render_test.cpp
  LIBS isocast_image isocast_io nlohmann_json::nlohmann_json)
add_dependencies(test_render_cli isocast)
