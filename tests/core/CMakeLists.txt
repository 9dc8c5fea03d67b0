isocast_test(test_core SOURCES volume_test.cpp geometry_test.cpp LIBS isocast_core)
