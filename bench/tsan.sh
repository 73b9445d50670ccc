#!/usr/bin/env bash
# ThreadSanitizer over cvml's parallel code (issue: groundwork, "one parallel runtime"). Builds
# build-tsan/ (gcc, -DCVML_SANITIZE=thread, no train/) and runs, each on 2 threads:
#   - common/'s tests: the parallel runtime (every index once, first error wins and cancels,
#     progress), atomic outputs, reports;
#   - cvml-synth: the world satellite render (parallel rows) and its utm-en tiles (parallel tiles),
#     sha256 of the tree (parallel files); VIGOR panoramas and RobotCar pinhole images (parallel
#     ground renders, small);
#   - cvml-stitch --register on those tiles (parallel phase correlation, tile decoding, strips,
#     own DEFLATE), and again feathered into a COG;
#   - cvml-sample on the mosaic: train and orientation modes, 40 poses (parallel warps + PNG writes);
#   - test cases of geo/ and data/ that run the stitcher, the sampler and the generator on 2
#     threads in-process (their trees made by the normal build's cvml-synth: build/ must exist).
# Exits non-zero on any ThreadSanitizer report outside tests/tsan.supp (which suppresses by
# library, with the reason, what lies inside the uninstrumented Debian libraries).
# Not part of CI (a sanitizer build of the libraries and the runs take ~10 minutes on 2 cores,
# beyond CI's budget next to the ASan step); run by hand:  bash bench/tsan.sh [WORKDIR]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=${1:-out/tsan}
t0=$(date +%s)
cmake -S . -B build-tsan -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCVML_SANITIZE=thread -DCVML_BUILD_TRAIN=OFF \
  -DCVML_WERROR=ON >/dev/null
cmake --build build-tsan -j "$(nproc)" --target cvml_tests_common cvml_tests_geo cvml_tests_data \
  cvml-synth cvml-stitch cvml-sample >/dev/null
t1=$(date +%s)
echo "tsan: build $((t1 - t0)) s"
rm -rf "$work" && mkdir -p "$work"
export TSAN_OPTIONS="halt_on_error=1 exitcode=66 second_deadlock_stack=1 suppressions=$PWD/tests/tsan.supp"
bin=build-tsan/bin
run() {  # run NAME COMMAND...: the command's output in $work/NAME.log, shown when it fails
  local name=$1; shift
  local s; s=$(date +%s)
  if ! "$@" >"$work/$name.log" 2>&1; then
    echo "tsan: $name FAILED (exit $?):" >&2; tail -60 "$work/$name.log" >&2; exit 1
  fi
  if grep -q "WARNING: ThreadSanitizer" "$work/$name.log"; then
    echo "tsan: $name: a ThreadSanitizer report:" >&2; grep -A30 "WARNING: ThreadSanitizer" "$work/$name.log" >&2; exit 1
  fi
  echo "tsan: $name clean ($(($(date +%s) - s)) s)"
}
run common $bin/cvml_tests_common
run synth $bin/cvml-synth -o "$work/synth" --parts world,tiles --schemes utm-en --size small --threads 2 --quiet
run synth-ground $bin/cvml-synth -o "$work/ground" --parts robotcar,vigor --vigor-cities Seattle --vigor-panoramas 40 \
  --vigor-area 200 --panorama-width 64 --ground-size 64 48 --point-sampling --threads 2 --quiet
run stitch-register $bin/cvml-stitch "$work/synth/tiles/utm-en" --pattern utm-en --src-crs EPSG:32630 --zoom 20 \
  --register --blend last -o "$work/r.tif" --threads 2 --quiet
run stitch-cog $bin/cvml-stitch "$work/synth/tiles/utm-en" --pattern utm-en --src-crs EPSG:32630 --zoom 20 \
  --cog -o "$work/c.tif" --threads 2 --quiet
# 40 poses on a circle inside the mosaic, in its CRS (EPSG:3857), headings all round.
read -r cx cy r < <(gdalinfo -json "$work/r.tif" | /usr/bin/python3 -c '
import json, sys
g = json.load(sys.stdin)["geoTransform"]; w, h = json.load(open(sys.argv[1]))["grid"]["width"], json.load(open(sys.argv[1]))["grid"]["height"]
print(g[0] + g[1] * w / 2, g[3] + g[5] * h / 2, 0.25 * min(w * g[1], -h * g[5]))' "$work/r.tif.json")
/usr/bin/python3 - "$cx" "$cy" "$r" >"$work/poses.csv" <<'PY'
import math, sys
cx, cy, r = map(float, sys.argv[1:])
print("x,y,heading")
for k in range(40):
    a = 2 * math.pi * k / 40
    print(f"{cx + r * math.cos(a)},{cy + r * math.sin(a)},{(k * 37) % 360}")
PY
run sample $bin/cvml-sample --poses "$work/poses.csv" --pose-crs EPSG:3857 --map "$work/r.tif" --resize 256 \
  --size 400 --threads 2 -o "$work/s" --quiet
run sample-orientations $bin/cvml-sample --poses "$work/poses.csv" --pose-crs EPSG:3857 --map "$work/r.tif" \
  --resize 128 --size 400 --mode orientations --threads 2 -o "$work/o" --quiet
[ -x build/bin/cvml-synth ] || { echo "tsan: build/bin/cvml-synth is missing (bash setup.sh first)" >&2; exit 1; }
export CVML_TEST_SYNTH_TOOL=$PWD/build/bin/cvml-synth
run test-stitch-blend $bin/cvml_tests_geo "blend last: identical to gdalbuildvrt + gdal_translate on the same tiles"
run test-stitch-register $bin/cvml_tests_geo "registration with one tile off moves that tile alone and leaves no hole"
run test-sampler $bin/cvml_tests_data "[sampler]"
run test-synth $bin/cvml_tests_data "misregistered tiles: content shifted by the recorded offset from the name"
echo "tsan: all clean ($(($(date +%s) - t0)) s in all)"
