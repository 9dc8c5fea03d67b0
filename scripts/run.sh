#!/usr/bin/env bash
# The main job on the built-in default dataset: installs what is missing,
# builds, then renders the CT-head phantom's bone surface to out/head.png
# (with its depth buffer out/head-depth.exr) and describes the phantom.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
ISOCAST=build/cli/isocast
"$ISOCAST" phantom head --out out/head --format nifti --force
"$ISOCAST" info out/head/head.nii.gz
"$ISOCAST" render --out out/head.png --depth out/head-depth.exr --stats
echo "isocast: wrote out/head.png (image) and out/head-depth.exr (depth, mm)"
