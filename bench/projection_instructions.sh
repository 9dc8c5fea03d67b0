#!/usr/bin/env bash
# Instructions of the projections' ray walk (callgrind, repeatable on a
# loaded machine, unlike wall-clock) of two isocast builds:
#   bash bench/projection_instructions.sh BASE_ISOCAST NEW_ISOCAST
# Counts every instruction of the per-pixel rays (the tiles of
# project_rays: camera ray, box clip, the walk's DDA, skip tests and
# samples), one thread, not the range tree's build nor the image's
# encoding. MIP, CVP (bone) and a Catmull-Rom MIP of the head phantom
# (256x256, oblique), MIP and CVP of the Philips CT (512x512). Needs
# valgrind (bench/inputs.sh, callgrind_count).
set -euo pipefail
base=${1:?base isocast binary}
new=${2:?new isocast binary}
source "$(dirname "$0")/inputs.sh"
bench_inputs "$new"
C='"camera": {"projection": "orthographic", "look_at": [0, 0, 0], "position": [188, -325.5, 136.8], "up": [0, 0, 1], "height_mm": 300}'
P='"camera": {"projection": "orthographic", "look_at": [0, 101, 769.5], "position": [188, -224.5, 906.3], "up": [0, 0, 1], "height_mm": 300}'
echo "{\"mode\": \"mip\", \"width\": 256, \"height\": 256, $C}" > "$tmp/mip.json"
echo "{\"mode\": \"cvp\", \"threshold\": 300, \"width\": 256, \"height\": 256, $C}" > "$tmp/cvp.json"
echo "{\"mode\": \"mip\", \"filter\": {\"name\": \"catmull-rom\"}, \"width\": 128, \"height\": 128, $C}" > "$tmp/cr.json"
echo "{\"mode\": \"mip\", \"width\": 512, \"height\": 512, $P}" > "$tmp/pmip.json"
echo "{\"mode\": \"cvp\", \"threshold\": 200, \"width\": 512, \"height\": 512, $P}" > "$tmp/pcvp.json"
philips=$real/dcm_qa_ct/In/Philips/S21610/S2010
# name|input (empty: the head phantom)|spec
scenes=(
  "head-mip||$tmp/mip.json"
  "head-cvp||$tmp/cvp.json"
  "head-mip-catmull-rom||$tmp/cr.json"
  "philips-ct-mip|$philips|$tmp/pmip.json"
  "philips-ct-cvp|$philips|$tmp/pcvp.json"
)
count() { callgrind_count 'tbb::detail::d1::start_for<*project_rays*>::execute*' "$@"; }
printf '%-24s %14s %14s %7s\n' scene base_instr new_instr ratio
for s in "${scenes[@]}"; do
  IFS='|' read -r name input spec <<<"$s"
  in=(); [ -n "$input" ] && in=(--input "$input")
  b=$(count "$base" project --threads 1 --out "$tmp/b.png" "${in[@]}" --spec "$spec")
  n=$(count "$new" project --threads 1 --out "$tmp/n.png" "${in[@]}" --spec "$spec")
  printf '%-24s %14d %14d %7.3f\n' "$name" "$b" "$n" "$(python3 -c "print($n / $b)")"
done
