#!/usr/bin/env bash
# The main job on built-in data (no download): a synthetic city with known truth, then every cvml
# tool that exists so far on it, writing into out/demo/. Run `bash setup.sh` first.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
bin=build/bin
out=out/demo
mkdir -p "$out"

echo "== cvml-synth: a small synthetic Oxford with tiles, a RobotCar tree and a VIGOR tree"
$bin/cvml-synth -o "$out/synth" --size small --seed 1 --overwrite

echo "== cvml-split: VIGOR same-area, cross-area and tuning splits of the synthetic tree"
$bin/cvml-split vigor --root "$out/synth/vigor" --check-images --samples all -o "$out/vigor_splits" --overwrite
$bin/cvml-split verify "$out/vigor_splits/manifest.json"

echo "== cvml-split: the seed-compatible split of the real VIGOR excerpt shipped in tests/data"
$bin/cvml-split vigor --root tests/data/vigor --cities NewYork,Seattle,Chicago --compat seed \
  -o "$out/vigor_excerpt_splits" --overwrite
echo "demo: outputs in $out/"
