# Sourced by the benchmark scripts (bench/iso_change.sh, bench/peers.sh,
# bench/frame_instructions.sh, bench/projection_instructions.sh): the
# inputs of the issue 13 scenes, made in a scratch folder, and
# callgrind_count (below).
#   bench_inputs ISOCAST
# sets $real (real data: $ISOCAST_REAL_DATA, default ../shared/data/real,
# read only) and $tmp (a scratch folder removed on exit), and writes
# $tmp/cthead.nhdr (a detached NRRD header naming the CT head's raw
# big-endian slices, read in place) and $tmp/sphere/sphere.nii.gz (the
# sphere phantom, 512x512x113, made by ISOCAST).
#   bench_big_ct RESAMPLE_VOLUME
# (after bench_inputs) writes $tmp/ct1000.nii, the 512x512x1000 CT: the CT
# head resampled trilinearly onto 512x512x1000 samples of the same extent
# (0.499 x 0.499 x 0.224 mm, int16, 524 MB) by RESAMPLE_VOLUME
# (build/bench/resample_volume, from bench/resample_volume.cpp); a real
# skull, so a real bone surface at 1500. About 10 s.
bench_inputs() {
  real=${ISOCAST_REAL_DATA:-../shared/data/real}
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  printf 'NRRD0004\ntype: uint16\ndimension: 3\nsizes: 256 256 113\nspacings: 1 1 2\nendian: big\nencoding: raw\ndata file: %s/cthead-unc/CThead/CThead.%%d 1 113 1\n' \
    "$(cd "$real" && pwd)" > "$tmp/cthead.nhdr"
  "$1" phantom sphere --slices 113 --format nifti --out "$tmp/sphere" >/dev/null
}
bench_big_ct() {
  [ -x "$1" ] || { echo "inputs.sh: $1 not built (cmake --build build --target resample_volume)" >&2; exit 2; }
  "$1" "$tmp/cthead.nhdr" "$tmp/ct1000.nii" 512 512 1000
}

# callgrind_count TOGGLE COMMAND...: the instructions COMMAND executes
# inside the function TOGGLE (callgrind, repeatable on a loaded machine,
# unlike wall-clock). Give one exact name: a pattern that also matches a
# nested function toggles the collection off inside it. Valgrind 3.19
# cannot decode the rdtscp that libhwy (pulled in by OpenImageIO) runs at
# load time, so a one-function stand-in for it is preloaded (made once in
# $tmp). Needs valgrind and bench_inputs first.
callgrind_count() {
  local toggle=$1
  shift
  if [ ! -f "$tmp/libhwyshim.so" ]; then
    printf 'HWY_0 { global: _ZN3hwy8platform15TimerResolutionEv; };\n' > "$tmp/hwy.map"
    printf 'unsigned long long f(void) __asm__("_ZN3hwy8platform15TimerResolutionEv");\nunsigned long long f(void) { return 1; }\n' > "$tmp/hwy.c"
    gcc -shared -fPIC -O2 -o "$tmp/libhwyshim.so" "$tmp/hwy.c" -Wl,--version-script="$tmp/hwy.map"
  fi
  LD_PRELOAD="$tmp/libhwyshim.so" valgrind --tool=callgrind --dump-instr=no --collect-atstart=no \
    --toggle-collect="$toggle" --callgrind-out-file="$tmp/cg.out" \
    "$@" 2>&1 | sed -n 's/.*Collected : \([0-9]*\).*/\1/p'
}
