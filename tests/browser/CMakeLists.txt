# The viewer in a real browser: headless Debian chromium driven by
# playwright-core (npm ci here, done by scripts/setup.sh). Fails with a clear
# message when node, chromium or playwright-core is missing.
find_program(ISOCAST_NODE node)
if(ISOCAST_NODE)
  add_test(NAME browser_viewer
           COMMAND ${ISOCAST_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/viewer_test.mjs
                   $<TARGET_FILE:isocast> ${CMAKE_CURRENT_BINARY_DIR}/artefacts ${ISOCAST_REAL_DATA}
           WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
else()
  add_test(NAME browser_viewer
           COMMAND sh -c "echo 'browser_viewer: node not found (scripts/setup.sh installs nodejs)' >&2; exit 1")
endif()
set_tests_properties(browser_viewer PROPERTIES TIMEOUT 600)

# The PACS browser against a live Orthanc (Debian's orthanc + orthanc-dicomweb
# on loopback, storage in a temporary folder): its own entry, so the main
# browser test does not wait for Orthanc.
if(ISOCAST_NODE)
  add_test(NAME browser_orthanc
           COMMAND ${ISOCAST_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/orthanc_test.mjs
                   $<TARGET_FILE:isocast> ${CMAKE_CURRENT_BINARY_DIR}/artefacts-orthanc ${ISOCAST_REAL_DATA}
           WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
  set_tests_properties(browser_orthanc PROPERTIES TIMEOUT 300 SKIP_RETURN_CODE 77)
endif()
