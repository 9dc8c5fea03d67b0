#!/usr/bin/env bash
# Frame time and iso-change time (new iso-value -> image ready) of two
# isocast builds on the same scenes, in one run, interleaved (base, new,
# base, new) so load on the machine hits both alike; the best of each.
#   bash bench/iso_change.sh BASE_ISOCAST NEW_ISOCAST [REPEAT] [THREADS] [RESAMPLE_VOLUME]
# A build's iso change is its iso_change_ms (measured directly: skips from
# the range tree, cast, composite), or for a build before the pipeline
# façade, which has none, its shell_ms + render_ms + composite_ms
# (everything between "scene known" and the image); setup is its shell_ms
# (the iso change's set-up before the cast: the skips), prep its prepare_ms
# (the range tree, once per volume). Real data from $ISOCAST_REAL_DATA
# (default ../shared/data/real).
# The 512x512x1000 CT (bench/inputs.sh, bench_big_ct) is made with
# RESAMPLE_VOLUME (default build/bench/resample_volume); "-" leaves it out.
set -euo pipefail
base=${1:?base isocast binary}
new=${2:?new isocast binary}
repeat=${3:-5}
threads=${4:-2}
resample=${5:-build/bench/resample_volume}
# The CT head (raw slices, read in place) and the sphere phantom in $tmp.
source "$(dirname "$0")/inputs.sh"
bench_inputs "$new"
scenes=(
  "head-phantom||400"
  "ct-head|$tmp/cthead.nhdr|1500"
  "philips-ct|$real/dcm_qa_ct/In/Philips/S21610/S2010|400"
  "sphere-512x512x113|$tmp/sphere/sphere.nii.gz|500"
)
if [ "$resample" != - ]; then
  bench_big_ct "$resample"
  scenes+=("ct-512x512x1000|$tmp/ct1000.nii|1500")
fi
field() { python3 -c "import json,sys; j=json.loads(sys.argv[1]); print(eval(sys.argv[2], {'j': j}, j))" "$1" "$2"; }
printf '%-20s %10s %10s %7s %12s %12s %7s %10s %10s %10s %10s\n' scene base_frame new_frame ratio base_iso_chg new_iso_chg ratio \
  base_setup new_setup base_prep new_prep
for s in "${scenes[@]}"; do
  IFS='|' read -r name input iso <<<"$s"
  args=(render --stats --repeat "$repeat" --threads "$threads" --iso "$iso")
  [ -n "$input" ] && args+=(--input "$input")
  bf=1e9; nf=1e9; bi=1e9; ni=1e9; bs=1e9; ns=1e9; bp=1e9; np=1e9
  for round in 1 2; do
    b=$("$base" "${args[@]}")
    n=$("$new" "${args[@]}")
    bf=$(field "$b" "min($bf, render_ms)")
    bi=$(field "$b" "min($bi, j.get('iso_change_ms', shell_ms + render_ms + composite_ms))")
    bs=$(field "$b" "min($bs, shell_ms)")
    nf=$(field "$n" "min($nf, render_ms)")
    ni=$(field "$n" "min($ni, iso_change_ms)")
    ns=$(field "$n" "min($ns, shell_ms)")
    bp=$(field "$b" "min($bp, j.get('prepare_ms', 0))")
    np=$(field "$n" "min($np, prepare_ms)")
  done
  printf '%-20s %10.1f %10.1f %7.2f %12.1f %12.1f %7.2f %10.1f %10.1f %10.1f %10.1f\n' "$name" "$bf" "$nf" \
    "$(field "{}" "$bf/$nf")" "$bi" "$ni" "$(field "{}" "$bi/$ni")" "$bs" "$ns" "$bp" "$np"
done
