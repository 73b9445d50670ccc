#!/usr/bin/env bash
# Installs every Debian 12 package cvml needs (only the missing ones), then configures and builds
# into build/. Idempotent: a second run installs nothing and rebuilds only what changed.
#   bash setup.sh            # Release build
#   CI=true bash setup.sh    # also -Werror (what .ci/run does)
# Extra CMake options can be passed through CVML_CMAKE_ARGS, e.g. CVML_CMAKE_ARGS=-DCVML_SANITIZE=ON.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

packages=(
  # toolchain
  cmake ninja-build g++ pkg-config
  # libraries (ARCHITECTURE.md: the stack)
  libgdal-dev libgeographiclib-dev libexpat1-dev libopencv-dev libopenimageio-dev openimageio-tools
  libtorch-dev libopenblas0-pthread libcli11-dev nlohmann-json3-dev libspdlog-dev libfmt-dev
  libssl-dev libxxhash-dev libtiff-dev libdeflate-dev libturbojpeg0-dev libtomlplusplus-dev
  # cvml-eval's figures (gnuplot's pngcairo terminal and a font for it)
  gnuplot-nox fonts-dejavu-core
  # tests: Catch2, and independent reference implementations to check against
  catch2 gdal-bin proj-bin geographiclib-tools python3-numpy python3-sklearn python3-gdal
  python3-opencv
  # benchmarks' peers (bench/loader: a PyTorch DataLoader)
  python3-torch
  # the fuzz targets (bench/fuzz.sh, and CI's sanitizer run of every parser): clang + libFuzzer
  clang-14 libclang-rt-14-dev
  # the tree's formatting (.clang-format; CI checks it)
  clang-format-14
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "setup: installing ${missing[*]}"
  sudo=""
  [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo apt-get update -q
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -q --no-install-recommends "${missing[@]}"
fi

werror=OFF
[ "${CI:-}" = "true" ] && werror=ON
# shellcheck disable=SC2086
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release -DCVML_WERROR=$werror ${CVML_CMAKE_ARGS:-}
cmake --build build -j "$(nproc)"
