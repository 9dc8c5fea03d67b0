#!/usr/bin/env bash
# The main job on the built-in default dataset: installs what is missing,
# builds, renders the CT-head phantom's bone surface to out/head.png (with
# its depth buffer out/head-depth.exr), then starts the rendering service
# with the built-in phantoms on 127.0.0.1 and prints the viewer's URL.
#   scripts/run.sh              render, then serve (Ctrl-C stops)
#   scripts/run.sh --no-serve   render only
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
ISOCAST=build/cli/isocast
"$ISOCAST" phantom head --out out/head --format nifti --force
"$ISOCAST" info out/head/head.nii.gz
"$ISOCAST" render --input out/head/head.nii.gz --out out/head.png --depth out/head-depth.exr --stats
echo "isocast: wrote out/head.png (image) and out/head-depth.exr (depth, mm)"
[ "${1:-}" = "--no-serve" ] && exit 0
exec "$ISOCAST" serve
