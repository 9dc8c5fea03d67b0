isocast_test(test_render_filters SOURCES filter_test.cpp field_test.cpp gradient_test.cpp LIBS isocast_render)
