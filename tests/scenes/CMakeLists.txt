isocast_test(test_scenes
  SOURCES tables_test.cpp composite_test.cpp
  LIBS isocast_render)
