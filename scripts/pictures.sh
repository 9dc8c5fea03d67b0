#!/usr/bin/env bash
# Regenerates the README pictures, docs/pictures/*.png, with the CLI from
# the built-in phantoms; each picture's scene (or projection spec) is
# docs/pictures/scenes/<name>.json.
#   scripts/pictures.sh                 uses build/cli/isocast
#   ISOCAST=path/to/isocast scripts/pictures.sh
set -euo pipefail
cd "$(dirname "$0")/.."
ISOCAST=${ISOCAST:-build/cli/isocast}
SCENES=docs/pictures/scenes
OUT=docs/pictures
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# The phantoms as NIfTI files (render and project take a path).
"$ISOCAST" phantom head --out "$work/head" --format nifti --force >/dev/null
"$ISOCAST" phantom colon --out "$work/colon" --format nifti --force >/dev/null
head_nii=$(ls "$work"/head/*.nii*)
colon_nii=$(ls "$work"/colon/*.nii*)

render() {  # name input
  "$ISOCAST" render --input "$2" --scene "$SCENES/$1.json" --out "$OUT/$1.png"
  echo "pictures: $OUT/$1.png"
}
project() {  # name input
  "$ISOCAST" project --input "$2" --spec "$SCENES/$1.json" --out "$OUT/$1.png"
  echo "pictures: $OUT/$1.png"
}

render tissues "$head_nii"       # skin, bone and teeth in colour, the near half of the skin cut away
render transparency "$head_nii"  # skin at opacity 0.3 over the bone (two depth layers)
render cut "$head_nii"           # an oblique cut plane with its grey-values (MPR face)
render endoscopy "$colon_nii"    # inside the colon, fov 150, point light at the eye
if "$ISOCAST" project --help >/dev/null 2>&1; then
  project mip "$head_nii"        # maximum intensity projection
  project cvp "$head_nii"        # closest vessel projection (first structure above 300 HU)
fi
