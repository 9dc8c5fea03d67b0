#!/usr/bin/env bash
# Builds the libFuzzer harnesses (clang, ASan + UBSan, build-fuzz/), makes
# their seed corpora and runs each for a while; new crashes are kept under
# build-fuzz/crashes/<harness>/ and make the script exit non-zero.
#
#   bash scripts/fuzz.sh                    # 300 s per harness
#   bash scripts/fuzz.sh --ci               # 60 s per harness (CI)
#   bash scripts/fuzz.sh --seconds 900 fuzz_dicom fuzz_nifti
#
# Caps (DCMTK's OSS-Fuzz harness style): inputs of at most 256 KiB
# (-max_len=262144) for the file formats; fuzz_http and fuzz_scene take
# inputs up to the server's body limit plus headers (1 MiB + 8 KiB), so
# over-long, deeply nested and chunked bodies reach the limits; one
# allocation at most 64 MiB (-malloc_limit_mb=64; see fuzz/README.md for why
# not 8), 2 GiB resident (-rss_limit_mb=2048), 30 s per input (-timeout=30).
# Inputs that grew the coverage stay in build-fuzz/corpus-work/<harness>/ and
# seed the next run.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
build="$root/build-fuzz"
seconds=300
ci=0
harnesses=()
while [ $# -gt 0 ]; do
  case "$1" in
    --ci) seconds=60; ci=1 ;;
    --seconds) seconds=$2; shift ;;
    --help|-h) sed -n '2,17p' "$0"; exit 0 ;;
    fuzz_*) harnesses+=("$1") ;;
    *) echo "fuzz.sh: unknown argument $1" >&2; exit 2 ;;
  esac
  shift
done
[ ${#harnesses[@]} -gt 0 ] || harnesses=(fuzz_dicom fuzz_nifti fuzz_nrrd fuzz_scene fuzz_http)

launcher=()
if command -v ccache >/dev/null; then
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
fi
CC=clang CXX=clang++ cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DISOCAST_FUZZ=ON -DISOCAST_TESTS=OFF -DISOCAST_BENCH=OFF "${launcher[@]}" >/dev/null
cmake --build "$build" -j2 --target fuzzers

seeds="$build/corpus"
# Seeds are read only when a harness's work corpus is empty (its first run).
for h in "${harnesses[@]}"; do
  if [ -z "$(ls -A "$build/corpus-work/$h" 2>/dev/null)" ]; then
    bash "$root/fuzz/make_corpus.sh" "$build" "$seeds"
    break
  fi
done

dict_of() {
  case "$1" in
    fuzz_dicom) echo dicom ;; fuzz_nifti) echo nifti ;; fuzz_nrrd) echo nrrd ;;
    fuzz_scene) echo json ;; fuzz_http) echo http ;;
  esac
}
# The largest input: the file formats as DCMTK's OSS-Fuzz harness; JSON and
# HTTP up to max_body_bytes (1 MiB, the default) plus a head.
max_len_of() {
  case "$1" in
    fuzz_http|fuzz_scene) echo $(((1 << 20) + 8192)) ;;
    *) echo 262144 ;;
  esac
}
seed_of() {
  case "$1" in
    fuzz_dicom) echo dicom ;; fuzz_nifti) echo nifti ;; fuzz_nrrd) echo nrrd ;;
    fuzz_scene) echo scene ;; fuzz_http) echo http ;;
  esac
}

export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:allocator_may_return_null=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
mkdir -p "$build/logs"
summary="$build/logs/summary.txt"
: >"$summary"
status=0
for h in "${harnesses[@]}"; do
  work="$build/corpus-work/$h"
  crashes="$build/crashes/$h"
  mkdir -p "$work" "$crashes"
  log="$build/logs/$h.log"
  echo "fuzz.sh: $h for $seconds s (log $log)"
  opts=(-max_len="$(max_len_of "$h")" -malloc_limit_mb=64 -rss_limit_mb=2048 -timeout=30
        -dict="$root/fuzz/$(dict_of "$h").dict" -artifact_prefix="$crashes/")
  # CI: a fixed seed, so a run explores the same inputs each time.
  [ "$ci" -eq 1 ] && opts+=(-seed=1)
  set +e
  if [ -z "$(ls -A "$work")" ]; then
    # First run: keep the seeds that add coverage (a merge), so later runs
    # start from a small corpus instead of re-reading every seed.
    echo "fuzz.sh: $h: merging $(ls "$seeds/$(seed_of "$h")" | wc -l) seeds into $work"
    "$build/fuzz/$h" -merge=1 "${opts[@]}" "$work" "$seeds/$(seed_of "$h")" >"$build/logs/$h-merge.log" 2>&1
  fi
  "$build/fuzz/$h" -max_total_time="$seconds" -print_final_stats=1 "${opts[@]}" "$work" >"$log" 2>&1
  rc=$?
  set -e
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | cut -d' ' -f2)
  ft=$(grep -o 'ft: [0-9]*' "$log" | tail -1 | cut -d' ' -f2)
  line=$(printf '%-11s %4s s  %9s inputs  %6s exec/s  cov %6s  ft %6s  exit %d' \
    "$h" "$seconds" "${execs:-?}" "${rate:-?}" "${cov:-?}" "${ft:-?}" "$rc")
  echo "$line" | tee -a "$summary"
  if [ "$rc" -ne 0 ]; then
    status=1
    grep -m3 -E 'ERROR|SUMMARY|Test unit written' "$log" | sed 's/^/    /' | tee -a "$summary"
  fi
done
echo "fuzz.sh: crashes (if any) under $build/crashes/; summary $summary"
exit $status
