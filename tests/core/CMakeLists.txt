isocast_test(test_core SOURCES volume_test.cpp geometry_test.cpp simd_test.cpp LIBS isocast_core)
