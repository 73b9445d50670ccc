#!/usr/bin/env bash
# The main job on built-in data (no download): a synthetic city with known truth, then the cvml
# tools on it, writing into out/demo/. Run `bash setup.sh` first (README's first command does).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
bin=build/bin
out=out/demo
threads=$(nproc)
mkdir -p "$out"

echo "== cvml-synth: a small synthetic Oxford: world, tiles, a RobotCar tree, a VIGOR tree"
$bin/cvml-synth -o "$out/synth" --size small --seed 1 --misregister 2 --threads "$threads" --overwrite

echo "== cvml-stitch: the seed-style utm-en tiles (misregistered by 2 px) into one registered mosaic"
$bin/cvml-stitch "$out/synth/tiles/utm-en" --pattern utm-en --src-crs EPSG:32630 --zoom 20 --register \
  -o "$out/oxford.tif" --threads "$threads" --overwrite

echo "== cvml-sample: heading-aligned 800 -> 512 px patches at every RobotCar pose"
$bin/cvml-sample --split robotcar --root "$out/synth/robotcar" --map "$out/synth/world/satellite.tif" \
  --resize 512 -o "$out/patches" --threads "$threads" --overwrite

echo "== cvml-split: VIGOR same-area, cross-area and tuning splits of the synthetic tree"
$bin/cvml-split vigor --root "$out/synth/vigor" --check-images --samples all -o "$out/vigor_splits" --overwrite
$bin/cvml-split verify "$out/vigor_splits/manifest.json"

echo "== cvml-split: RobotCar lists from the synthetic traversals"
dates=($(ls "$out/synth/robotcar/traversals" | sed 's/\.csv$//' | sort))
$bin/cvml-split robotcar --traversals "$out/synth/robotcar/traversals" \
  --role "${dates[0]}=training" --role "${dates[1]}=training" --role "${dates[2]}=validation" \
  --role "${dates[3]}=test" --role "${dates[4]}=test" --role "${dates[5]}=test" -o "$out/robotcar_lists" --overwrite

echo "== cvml-split: the seed-compatible split of the real VIGOR excerpt shipped in tests/data"
$bin/cvml-split vigor --root tests/data/vigor --cities NewYork,Seattle,Chicago --compat seed \
  -o "$out/vigor_excerpt_splits" --overwrite
echo "demo: outputs in $out/"
