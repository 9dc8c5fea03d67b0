#!/usr/bin/env bash
# Builds the fuzzers' seed corpora under OUT (inside the build folder; never
# in the repository, never in the real data, which is only read):
#   OUT/dicom  phantom series (fuzz_make_corpus), the same re-encoded as RLE,
#              JPEG lossless, JPEG baseline and JPEG-LS (DCMTK's dcmcrle,
#              dcmcjpeg, dcmcjpls when installed, plus deflated with dcmconv),
#              and every real DICOM file of at most 256 KiB;
#   OUT/nifti  phantom .nii/.nii.gz and the real NIfTI files up to 256 KiB;
#   OUT/nrrd   phantom NRRD files;
#   OUT/scene  scenes and re-compositing changes;
#   OUT/http   requests written by fuzz_http itself (real volume/render ids).
# Usage: fuzz/make_corpus.sh BUILD_DIR OUT [REAL_DATA_DIR]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
build=$1
out=$2
real=${3:-${ISOCAST_REAL_DATA:-$here/../../shared/data/real}}
max=262144

rm -rf "$out"
mkdir -p "$out"
"$build/fuzz/fuzz_make_corpus" "$out"

# Compressed and deflated variants of a few phantom slices.
enc_dir="$out/dicom"
for f in "$out"/dicom/cone_0016.dcm "$out"/dicom/cube_0001.dcm "$out"/dicom/head_0001.dcm; do
  [ -f "$f" ] || continue
  b=$(basename "$f" .dcm)
  if command -v dcmcrle >/dev/null; then dcmcrle "$f" "$enc_dir/$b-rle.dcm" 2>/dev/null || true; fi
  if command -v dcmcjpeg >/dev/null; then
    dcmcjpeg --encode-lossless-sv1 "$f" "$enc_dir/$b-jpeg-sv1.dcm" 2>/dev/null || true
    dcmcjpeg --encode-lossless "$f" "$enc_dir/$b-jpeg-lossless.dcm" 2>/dev/null || true
    dcmcjpeg --encode-extended "$f" "$enc_dir/$b-jpeg-extended.dcm" 2>/dev/null || true
  fi
  if command -v dcmcjpls >/dev/null; then
    dcmcjpls --encode-lossless "$f" "$enc_dir/$b-jpls.dcm" 2>/dev/null || true
  fi
  if command -v dcmconv >/dev/null; then
    dcmconv --write-xfer-deflated "$f" "$enc_dir/$b-deflated.dcm" 2>/dev/null || true
    dcmconv --write-xfer-implicit "$f" "$enc_dir/$b-implicit.dcm" 2>/dev/null || true
    dcmconv --write-xfer-big "$f" "$enc_dir/$b-big.dcm" 2>/dev/null || true
  fi
done

# Real data: copies of small files (read only; the copies live under OUT).
n=0
if [ -d "$real" ]; then
  while IFS= read -r -d '' f; do
    name=$(printf '%s' "${f#"$real"/}" | tr '/ ' '__')
    case "$f" in
      *.nii|*.nii.gz) cp "$f" "$out/nifti/real_$name" ;;
      *.md|*.json|*.txt|*.bval|*.bvec) ;;
      *) if dd if="$f" bs=1 skip=128 count=4 2>/dev/null | LC_ALL=C grep -aqx DICM; then cp "$f" "$out/dicom/real_$name"; fi ;;
    esac
    n=$((n + 1))
  done < <(find "$real" -type f -size -$((max + 1))c -print0)
fi

# HTTP seeds: the harness loads its volumes, renders once, writes requests.
ISOCAST_FUZZ_HTTP_SEEDS="$out/http" "$build/fuzz/fuzz_http" >/dev/null 2>&1 || {
  echo "make_corpus: fuzz_http could not write its seeds" >&2
  exit 1
}

for d in dicom nifti nrrd scene http; do
  printf 'make_corpus: %-6s %5d seeds\n' "$d" "$(find "$out/$d" -type f | wc -l)"
done
