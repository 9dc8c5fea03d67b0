#!/usr/bin/env bash
# isocast set-up: installs the Debian 12 packages the project needs (skipping
# those already present), then configures and builds.
#   scripts/setup.sh            install + release build in build/
#   scripts/setup.sh --asan     also configure + build build-asan/ (ASan+UBSan)
#   scripts/setup.sh --deps     install packages only
#   scripts/setup.sh --bench    also the benchmarks (bench/, server_bench; never
#                               needed by CI, which builds none)
#   scripts/setup.sh --peers    also the benchmarks, the benchmark peers (VTK 9,
#                               Embree 3) and bench/peers (docs/bench/README.md)
set -euo pipefail
cd "$(dirname "$0")/.."

PACKAGES=(
  build-essential cmake ninja-build pkg-config git
  libdcmtk-dev dcmtk libnifti2-dev zlib1g-dev libdeflate-dev libopenjp2-7-dev
  libcpp-httplib-dev libturbojpeg0-dev nlohmann-json3-dev libopenimageio-dev openimageio-tools python3-imath
  libgtest-dev libgmock-dev libbenchmark-dev libtbb-dev libcli11-dev
  dicom3tools dcm2niix python3-nibabel
  chromium nodejs orthanc orthanc-dicomweb
  clang libclang-rt-14-dev ccache
  haproxy curl libspdlog-dev
)
# The extract-then-render peer of bench/peers.sh (--peers only): about 91 MB
# of archives, 123 packages, 482 MB on disk (docs/bench/README.md).
PEER_PACKAGES=(libembree-dev libvtk9-dev)

want_asan=0
deps_only=0
want_peers=0
want_bench=0
for a in "$@"; do
  case "$a" in
    --asan) want_asan=1 ;;
    --peers) want_peers=1; want_bench=1 ;;
    --bench) want_bench=1 ;;
    --deps) deps_only=1 ;;
    *) echo "setup.sh: unknown option $a" >&2; exit 2 ;;
  esac
done

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
if [ "${#missing[@]}" -gt 0 ]; then
  echo "setup: installing ${missing[*]}" >&2
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  # With recommends: OpenImageIO's CMake package names files from its recommended tools.
  $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
else
  echo "setup: all packages present" >&2
fi
if [ "$want_peers" -eq 1 ]; then
  peers_missing=()
  for p in "${PEER_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || peers_missing+=("$p")
  done
  if [ "${#peers_missing[@]}" -gt 0 ]; then
    echo "setup: installing the peers ${peers_missing[*]}" >&2
    [ "$(id -u)" -ne 0 ] && PSUDO="sudo" || PSUDO=""
    # Without VTK's recommends (Qt designer plugins, more MPI tooling): the peer needs none.
    DEBIAN_FRONTEND=noninteractive $PSUDO apt-get install -y -qq --no-install-recommends "${peers_missing[@]}" >/dev/null
  fi
fi
# The browser test's npm packages (playwright-core), from the committed lock file.
if [ -f tests/browser/package-lock.json ]; then
  if ! command -v npm >/dev/null; then
    [ "$(id -u)" -ne 0 ] && NPM_SUDO="sudo" || NPM_SUDO=""
    DEBIAN_FRONTEND=noninteractive $NPM_SUDO apt-get install -y -qq --no-install-recommends npm >/dev/null
  fi
  (cd tests/browser && npm ci --no-audit --no-fund --silent)
fi
[ "$deps_only" -eq 1 ] && exit 0

JOBS=$(nproc)
# ccache makes rebuilds (and the TSan and fuzz builds of the same sources) cheap.
LAUNCHER=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
# Benchmarks only on request (--bench, --peers): the tests need none, so
# CI's builds stay lean. Stated every time, so a build/ configured with
# --bench once goes back to lean without it.
# (ISOCAST_PEERS is an option of bench/, so it is named only with the benchmarks.)
BENCH=(-DISOCAST_BENCH=OFF)
[ "$want_bench" -eq 1 ] && BENCH=(-DISOCAST_BENCH=ON -DISOCAST_PEERS=OFF)
[ "$want_peers" -eq 1 ] && BENCH=(-DISOCAST_BENCH=ON -DISOCAST_PEERS=ON)
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release "${LAUNCHER[@]}" "${BENCH[@]}" >/dev/null
cmake --build build -j "$JOBS"
if [ "$want_asan" -eq 1 ]; then
  cmake -S . -B build-asan -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DISOCAST_SANITIZE=ON \
    -DISOCAST_BENCH=OFF "${LAUNCHER[@]}" >/dev/null
  cmake --build build-asan -j "$JOBS"
fi
