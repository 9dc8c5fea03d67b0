# bench/peers: VTK 9 flying edges -> mesh -> Embree 3 BVH -> cast, beside
# isocast (libvtk9-dev, libembree-dev: scripts/setup.sh --peers).
find_package(embree 3 QUIET)
find_package(VTK 9 QUIET COMPONENTS CommonCore CommonDataModel FiltersCore)
if(NOT embree_FOUND OR NOT VTK_FOUND)
  message(STATUS "bench/peers: not built (needs libembree-dev and libvtk9-dev: scripts/setup.sh --peers)")
  return()
endif()
add_executable(peers peers.cpp peers_vtk.cpp)
target_link_libraries(peers PRIVATE isocast_render isocast_samples isocast_io embree ${VTK_LIBRARIES}
  TBB::tbb nlohmann_json::nlohmann_json)
vtk_module_autoinit(TARGETS peers MODULES ${VTK_LIBRARIES})
# VTK 9.1's vtkSMPTools.h does not parse as C++20 (a template-id as a
# constructor name): its one source is C++17 (the later -std wins).
set_source_files_properties(peers_vtk.cpp PROPERTIES COMPILE_OPTIONS "-std=c++17")
