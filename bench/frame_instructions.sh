#!/usr/bin/env bash
# Instructions of one frame's casts (callgrind, repeatable on a loaded
# machine, unlike wall-clock) of two isocast builds on the issue 13 scenes:
#   bash bench/frame_instructions.sh BASE_ISOCAST NEW_ISOCAST
# Counts every instruction inside LayerRenderer::render (the whole frame:
# its buffers, the per-tissue coverage of kept bricks, the tiles, every
# pixel's ray, traversal, refinement and gradient; FRAME_COUNT=cast counts
# only LayerRenderer::Impl::cast*, the measure before branch cover13,
# which depends on what the compiler inlines), one thread, 512x512, one
# bone surface, epsilon 0.001 mm. Needs valgrind (bench/inputs.sh,
# callgrind_count).
set -euo pipefail
base=${1:?base isocast binary}
new=${2:?new isocast binary}
source "$(dirname "$0")/inputs.sh"
bench_inputs "$new"
O='"projection": "orthographic", "look_at": [0, 0, 0], "height_mm": 300'
echo "{\"width\": 512, \"height\": 512, \"camera\": {$O, \"position\": [188, -325.5, 136.8], \"up\": [0, 0, 1]}, \"tissues\": [{\"iso\": 400}]}" > "$tmp/oblique.json"
echo "{\"width\": 512, \"height\": 512, \"camera\": {$O, \"position\": [0, 0, -400], \"up\": [0, 1, 0]}, \"tissues\": [{\"iso\": 1500}]}" > "$tmp/below.json"
# The Philips CT lies around (0, 101, 769.5) mm in LPS, not the origin: the
# same oblique view, centred on it (an origin-centred view hits nothing).
P='"projection": "orthographic", "look_at": [0, 101, 769.5], "height_mm": 300'
echo "{\"width\": 512, \"height\": 512, \"camera\": {$P, \"position\": [188, -224.5, 906.3], \"up\": [0, 0, 1]}, \"tissues\": [{\"iso\": 400}]}" > "$tmp/philips.json"
# name|input (empty: the head phantom)|scene or iso arguments
scenes=(
  "head-phantom-anterior||--iso 400"
  "head-phantom-oblique||--scene $tmp/oblique.json"
  "ct-head-below|$tmp/cthead.nhdr|--scene $tmp/below.json"
  "philips-ct-oblique|$real/dcm_qa_ct/In/Philips/S21610/S2010|--scene $tmp/philips.json"
  "sphere-512x512x113|$tmp/sphere/sphere.nii.gz|--iso 500"
)
# One exact name (bench/inputs.sh, callgrind_count).
toggle='isocast::LayerRenderer::render(int, bool) const'
[ "${FRAME_COUNT:-}" = cast ] && toggle='isocast::LayerRenderer::Impl::cast*'
count() { callgrind_count "$toggle" "$@"; }
printf '%-24s %14s %14s %7s\n' scene base_instr new_instr ratio
for s in "${scenes[@]}"; do
  IFS='|' read -r name input args <<<"$s"
  in=(); [ -n "$input" ] && in=(--input "$input")
  # shellcheck disable=SC2086
  b=$(count "$base" render --threads 1 --out "$tmp/b.png" "${in[@]}" $args)
  # shellcheck disable=SC2086
  n=$(count "$new" render --threads 1 --out "$tmp/n.png" "${in[@]}" $args)
  printf '%-24s %14d %14d %7.3f\n' "$name" "$b" "$n" "$(python3 -c "print($n / $b)")"
done
