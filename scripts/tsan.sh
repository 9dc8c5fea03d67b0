#!/usr/bin/env bash
# ThreadSanitizer run of the multi-threaded tests: the renderer and its
# TBB-parallel parts, the DICOM loader, the HTTP service and its load,
# fault and hostile-client tests. Builds build-tsan/ (RelWithDebInfo,
# -DISOCAST_TSAN=ON) with only those targets, then runs them with halt_on_error=1: any report fails.
#   scripts/tsan.sh               build and run
#   scripts/tsan.sh --build-only  build only
# JOBS=N limits the build's parallelism (default: every core).
set -euo pipefail
cd "$(dirname "$0")/.."

build_only=0
for a in "$@"; do
  case "$a" in
    --build-only) build_only=1 ;;
    *) echo "tsan.sh: unknown option $a" >&2; exit 2 ;;
  esac
done

# The test binaries whose code runs on more than one thread. Not test_dicom:
# its only threads are oneTBB's (parallel decode), whose reports the
# suppressions drop, and its real-data loads take many minutes under TSan.
TARGETS=(test_render test_render_shell test_scenes test_server test_server_faults test_hostile_http test_server_identity)

launcher=()
if command -v ccache >/dev/null; then
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
fi
cmake -S . -B build-tsan -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DISOCAST_TSAN=ON \
  -DISOCAST_BENCH=OFF "${launcher[@]}" >/dev/null
cmake --build build-tsan -j "${JOBS:-$(nproc)}" --target "${TARGETS[@]}"
[ "$build_only" -eq 1 ] && exit 0

# halt_on_error: the first race fails its test binary. The suppressions
# file names only reports from inside libraries we do not build.
# history_size=7 (the largest): TSan keeps enough history to restore the
# other thread's stack; with less it prints "failed to restore the stack"
# and the libtbb frame the suppression matches on is lost.
export TSAN_OPTIONS="halt_on_error=1 second_deadlock_stack=1 history_size=7 suppressions=$PWD/scripts/tsan.supp"
regex="^($(IFS='|'; echo "${TARGETS[*]}"))\$"
echo "== tests (ThreadSanitizer)"
# SeriesTest.* loads real CT series (and runs `isocast project`/`render` on
# them as child processes) to check the series choice, not threads; under
# TSan one load took minutes, past the tests' deadlines. They run in the
# release and ASan suites; the loader pool's threading is tested here by
# test_server_faults.
GTEST_FILTER='-SeriesTest.*' ctest --test-dir build-tsan --output-on-failure -R "$regex"
