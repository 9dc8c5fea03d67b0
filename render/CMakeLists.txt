# isocast_render: filters, gradients, shells, traversal, cameras, buffers,
# shading. Knows nothing of files, DCMTK or HTTP.
file(GLOB ISOCAST_RENDER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(isocast_render STATIC ${ISOCAST_RENDER_SOURCES})
target_link_libraries(isocast_render PUBLIC isocast_core PRIVATE TBB::tbb Threads::Threads nlohmann_json::nlohmann_json)
# The walk's hot loops at fixed alignments (functions at 64 bytes, loops
# at 32): left to the defaults, unrelated edits to traverse.cpp moved them
# and a frame swung by up to 9 % on the 2-core AMD EPYC measured (the CT
# head, 7.3 -> 7.8 ms with fewer instructions; docs/bench/README.md).
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/traverse.cpp PROPERTIES
                              COMPILE_OPTIONS "-falign-functions=64;-falign-loops=32")
endif()
