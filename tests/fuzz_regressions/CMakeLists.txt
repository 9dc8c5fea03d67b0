isocast_test(test_fuzz_regressions
  SOURCES fuzz_regressions_test.cpp
  LIBS isocast_render isocast_io)
