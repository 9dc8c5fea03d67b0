#!/usr/bin/env bash
# Installs, builds and runs the whole test suite: the release build, then
# the same suite under AddressSanitizer + UndefinedBehaviorSanitizer.
#   scripts/test.sh            both builds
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
fi
