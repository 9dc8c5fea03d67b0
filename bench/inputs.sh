# Sourced by the benchmark scripts (bench/iso_change.sh, bench/peers.sh):
# the inputs of the issue 13 scenes, made in a scratch folder.
#   bench_inputs ISOCAST
# sets $real (real data: $ISOCAST_REAL_DATA, default ../shared/data/real,
# read only) and $tmp (a scratch folder removed on exit), and writes
# $tmp/cthead.nhdr (a detached NRRD header naming the CT head's raw
# big-endian slices, read in place) and $tmp/sphere/sphere.nii.gz (the
# sphere phantom, 512x512x113, made by ISOCAST).
bench_inputs() {
  real=${ISOCAST_REAL_DATA:-../shared/data/real}
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  printf 'NRRD0004\ntype: uint16\ndimension: 3\nsizes: 256 256 113\nspacings: 1 1 2\nendian: big\nencoding: raw\ndata file: %s/cthead-unc/CThead/CThead.%%d 1 113 1\n' \
    "$(cd "$real" && pwd)" > "$tmp/cthead.nhdr"
  "$1" phantom sphere --slices 113 --format nifti --out "$tmp/sphere" >/dev/null
}
