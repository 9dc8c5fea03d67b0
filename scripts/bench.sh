#!/usr/bin/env bash
# The speed-accuracy benchmark of the renderer issue, on the CT-head-sized
# phantom and on the largest real CT of ../shared/data/real, written to
# docs/bench/ (CSV + SVG chart) and printed as tables.
#   scripts/bench.sh [--quick]   (--quick: 256 and 512 only, 3 repeats)
set -euo pipefail
cd "$(dirname "$0")/.."
ISOCAST=build/cli/isocast
[ -x "$ISOCAST" ] || bash scripts/setup.sh
REAL="${ISOCAST_REAL_DATA:-../shared/data/real}"
args=(--sizes 256,512,1024 --repeat 5)
[ "${1:-}" = "--quick" ] && args=(--sizes 256,512 --repeat 3)
mkdir -p docs/bench
"$ISOCAST" bench --name "head phantom 256x256x113" "${args[@]}" \
  --csv docs/bench/head.csv --svg docs/bench/head.svg | tee docs/bench/head.txt
PHILIPS="$REAL/dcm_qa_ct/In/Philips/S21610/S2010"
if [ -d "$PHILIPS" ]; then
  "$ISOCAST" bench --input "$PHILIPS" --name "Philips CT 512x512x54 (tilted)" --iso 400 "${args[@]}" \
    --csv docs/bench/philips-ct.csv --svg docs/bench/philips-ct.svg | tee docs/bench/philips-ct.txt
fi
"$ISOCAST" --version
nproc | sed 's/^/cores: /'
