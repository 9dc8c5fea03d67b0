# isocast_render: filters, gradients, shells, traversal, cameras, buffers,
# shading. Knows nothing of files, DCMTK or HTTP.
file(GLOB ISOCAST_RENDER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(isocast_render STATIC ${ISOCAST_RENDER_SOURCES})
target_link_libraries(isocast_render PUBLIC isocast_core PRIVATE TBB::tbb Threads::Threads nlohmann_json::nlohmann_json)
