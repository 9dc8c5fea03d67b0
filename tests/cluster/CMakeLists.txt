# Three nodes behind HAProxy on loopback (issue 17): scripts/cluster.sh and
# the balancer's routing, failover and rolling restart. A script test (no
# compiled target); exits 77, shown as skipped, without haproxy or curl.
find_program(ISOCAST_PYTHON3 python3 PATHS /usr/bin NO_DEFAULT_PATH)
if(NOT ISOCAST_PYTHON3)
  find_program(ISOCAST_PYTHON3 python3)
endif()
if(ISOCAST_PYTHON3)
  add_test(NAME cluster_haproxy
           COMMAND ${ISOCAST_PYTHON3} ${CMAKE_CURRENT_SOURCE_DIR}/cluster_test.py $<TARGET_FILE:isocast>)
  set_tests_properties(cluster_haproxy PROPERTIES TIMEOUT 120 SKIP_RETURN_CODE 77)
endif()
