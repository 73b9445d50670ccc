#!/usr/bin/env bash
# The main job on built-in data (no download): runs every cvml tool that exists so far on the
# data shipped in tests/data, writing into out/demo/. Run `bash setup.sh` first.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
bin=build/bin
out=out/demo
mkdir -p "$out"

echo "== cvml-split: VIGOR same-area + tuning splits from the real VIGOR excerpt, seed-compatible"
$bin/cvml-split vigor --root tests/data/vigor --cities NewYork,Seattle,Chicago --compat seed \
  --samples all -o "$out/vigor_splits" --overwrite
$bin/cvml-split verify "$out/vigor_splits/manifest.json"
echo "demo: outputs in $out/"
