# Benchmarks (Google Benchmark and `isocast bench`).
file(GLOB _bench_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_bench.cpp)
foreach(_src ${_bench_sources})
  get_filename_component(_name ${_src} NAME_WE)
  add_executable(${_name} ${_src})
  target_link_libraries(${_name} PRIVATE isocast_render isocast_samples isocast_io benchmark::benchmark)
endforeach()

# The extract-then-render peer (bench/peers/, run by bench/peers.sh): only
# with -DISOCAST_PEERS=ON (scripts/setup.sh --peers) and VTK 9 and Embree 3
# found. Never in CI.
option(ISOCAST_PEERS "Build bench/peers (VTK flying edges + Embree)" OFF)
if(ISOCAST_PEERS)
  add_subdirectory(peers)
endif()

# The 512x512x1000 CT of bench/inputs.sh (bench_big_ct): a real volume
# resampled onto a larger grid, written into the scripts' scratch folder.
add_executable(resample_volume resample_volume.cpp)
target_link_libraries(resample_volume PRIVATE isocast_io TBB::tbb)
