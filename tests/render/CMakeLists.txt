isocast_test(test_render
  SOURCES linear_field_test.cpp cubic_roots_test.cpp extremes_test.cpp renderer_test.cpp scene_json_test.cpp
  LIBS isocast_render)
