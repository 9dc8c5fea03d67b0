#!/usr/bin/env bash
# isocast beside the extract-then-render peer (issue 13), on the same
# scenes, cameras, image size and threads, in one run:
#   isocast: `isocast render --stats --repeat R --threads T --scene S`
#     (the CLI, the product path): frame (render_ms, best), iso change
#     (iso_change_ms: new iso-value -> image ready, best), prepare_ms (the
#     filter's range tree, once per volume and filter);
#   peer: build/bench/peers/peers (VTK 9 vtkFlyingEdges3D -> mesh ->
#     Embree 3 BVH -> the same camera rays): flying edges, BVH build, cast;
#   depth errors of both against isocast's exact mode (voxels of the
#     smallest spacing; p99 over pixels both hit; hit/miss disagreements).
#   bash bench/peers.sh [ISOCAST] [PEERS] [REPEAT] [THREADS] [SIZE] [RESAMPLE_VOLUME]  > table
# The 512x512x1000 CT (bench/inputs.sh, bench_big_ct) is made with
# RESAMPLE_VOLUME (default build/bench/resample_volume); "-" leaves it out.
# Writes the CSV to $PEERS_CSV (default peers.csv in the current folder).
# Needs bench/peers built: scripts/setup.sh --peers. Real data from
# $ISOCAST_REAL_DATA (default ../shared/data/real), read only.
set -euo pipefail
isocast=${1:-build/cli/isocast}
peers=${2:-build/bench/peers/peers}
repeat=${3:-5}
threads=${4:-2}
size=${5:-512}
resample=${6:-build/bench/resample_volume}
csv=${PEERS_CSV:-peers.csv}
[ -x "$peers" ] || { echo "peers.sh: $peers not built (scripts/setup.sh --peers)" >&2; exit 2; }
# The CT head (raw slices, read in place) and the sphere phantom in $tmp.
source "$(dirname "$0")/inputs.sh"
bench_inputs "$isocast"
# name|input (empty: the head phantom)|iso|view
scenes=(
  "head-phantom||400|oblique"
  "ct-head|$tmp/cthead.nhdr|1500|below"
  "philips-ct|$real/dcm_qa_ct/In/Philips/S21610/S2010|400|oblique"
  "sphere-512x512x113|$tmp/sphere/sphere.nii.gz|500|perspective"
)
if [ "$resample" != - ]; then
  bench_big_ct "$resample"
  scenes+=("ct-512x512x1000|$tmp/ct1000.nii|1500|below")
fi
field() { python3 -c "import json,sys; j=json.loads(sys.argv[1]); print(eval(sys.argv[2], {}, j))" "$1" "$2"; }
echo "scene,dims,view,triangles,isocast_frame_ms,isocast_iso_change_ms,isocast_prepare_ms,isocast_p99_vox,isocast_disagree,embree_cast_ms,flying_edges_ms,bvh_ms,peer_iso_change_ms,embree_p99_vox,embree_disagree,exact_hits,frame_ratio,iso_change_ratio" > "$csv"
printf '%-19s %-12s %9s %9s %8s %8s %9s %9s %9s %9s %9s %9s %7s %7s\n' scene view tris iso_frame iso_chg \
  prep iso_p99 emb_cast fe_ms bvh_ms peer_chg emb_p99 frame_x chg_x
for s in "${scenes[@]}"; do
  IFS='|' read -r name input iso view <<<"$s"
  pargs=(--iso "$iso" --view "$view" --size "$size" --threads "$threads" --repeat "$repeat" --scene-out "$tmp/$name.json")
  [ -n "$input" ] && pargs+=(--input "$input")
  p=$("$peers" "${pargs[@]}")
  iargs=(render --stats --repeat "$repeat" --threads "$threads" --iso "$iso" --scene "$tmp/$name.json")
  [ -n "$input" ] && iargs+=(--input "$input")
  i=$("$isocast" "${iargs[@]}")
  dims=$(field "$p" "'x'.join(str(d) for d in dims)")
  frame=$(field "$i" "render_ms"); chg=$(field "$i" "iso_change_ms"); prep=$(field "$i" "prepare_ms")
  ip99=$(field "$p" "isocast_error.get('p99', float('nan'))"); idis=$(field "$p" "isocast_error['hit_miss_disagreements']")
  cast=$(field "$p" "embree_cast_ms"); fe=$(field "$p" "flying_edges_ms"); bvh=$(field "$p" "bvh_ms")
  pchg=$(field "$p" "peer_iso_change_ms"); ep99=$(field "$p" "embree_error.get('p99', float('nan'))")
  edis=$(field "$p" "embree_error['hit_miss_disagreements']"); hits=$(field "$p" "embree_error['exact_hits']")
  tris=$(field "$p" "triangles")
  fx=$(field "{}" "$frame/$cast"); cx=$(field "{}" "$pchg/$chg")
  echo "$name,$dims,$view,$tris,$frame,$chg,$prep,$ip99,$idis,$cast,$fe,$bvh,$pchg,$ep99,$edis,$hits,$fx,$cx" >> "$csv"
  printf '%-19s %-12s %9d %9.1f %8.1f %8.1f %9.2g %9.1f %9.1f %9.1f %9.1f %9.2g %7.2f %7.1f\n' "$name" "$view" "$tris" \
    "$frame" "$chg" "$prep" "$ip99" "$cast" "$fe" "$bvh" "$pchg" "$ep99" "$fx" "$cx"
done
echo "frame_x: isocast frame / Embree cast (target <= 1); chg_x: (flying edges + BVH + cast) / isocast iso change (target >= 20)"
