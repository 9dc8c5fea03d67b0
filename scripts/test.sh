#!/usr/bin/env bash
# Installs, builds and runs the whole test suite: the release build, then
# the same suite under AddressSanitizer + UndefinedBehaviorSanitizer, then
# the multi-threaded tests under ThreadSanitizer (scripts/tsan.sh), then a
# short libFuzzer run of every harness (scripts/fuzz.sh --ci, 60 s each).
#   scripts/test.sh            all of it
#   scripts/test.sh --quick    release build only
set -euo pipefail
cd "$(dirname "$0")/.."
quick=0
[ "${1:-}" = "--quick" ] && quick=1

if [ "$quick" -eq 1 ]; then
  bash scripts/setup.sh
else
  bash scripts/setup.sh --asan
fi

JOBS=$(nproc)
echo "== tests (release)"
ctest --test-dir build --output-on-failure -j "$JOBS"
if [ "$quick" -eq 0 ]; then
  echo "== tests (AddressSanitizer + UndefinedBehaviorSanitizer)"
  ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
    ctest --test-dir build-asan --output-on-failure -j "$JOBS"
  echo "== tests (ThreadSanitizer)"
  bash scripts/tsan.sh
  echo "== fuzzing (libFuzzer, 60 s per harness)"
  bash scripts/fuzz.sh --ci
fi
