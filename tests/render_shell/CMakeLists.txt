isocast_test(test_render_shell SOURCES shell_test.cpp range_tree_test.cpp LIBS isocast_render TBB::tbb)
