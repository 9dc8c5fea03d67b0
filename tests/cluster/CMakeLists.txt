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

# The viewer through the balancer while its node dies (headless chromium,
# tests/browser's playwright-core; about 18 s). Release build only: what it
# checks is routing and the viewer's recovery, which a sanitizer build does
# not check better, and CI's time is short.
find_program(ISOCAST_NODE node)
if(ISOCAST_NODE AND NOT ISOCAST_SANITIZE AND NOT ISOCAST_TSAN)
  add_test(NAME cluster_browser
           COMMAND ${ISOCAST_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/failover_browser.mjs $<TARGET_FILE:isocast>)
  set_tests_properties(cluster_browser PROPERTIES TIMEOUT 180)
endif()
