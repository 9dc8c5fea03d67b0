isocast_test(test_endoscopy
  SOURCES endoscopy_test.cpp
  LIBS isocast_render isocast_samples)
