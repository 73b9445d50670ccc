#!/usr/bin/env bash
# bench/loader: cvml's shared-memory loader vs a PyTorch DataLoader peer (bench/loader/peer.py) on
# the same synthetic data, in one run: samples/s at 1 and 2 workers for both, the ratio, cvml's
# scaling against W x its own single-worker rate, the trainer-side cost per batch and the memory
# of parent + workers. The tree uses the real datasets' image sizes: RobotCar ground images
# 1280 x 960 (the stereo centre camera), VIGOR panoramas 2048 x 1024 (JPEG).
# Goal (issue: the shared-memory loader): >= 1.5x the peer at W = 2, >= 90 % of ideal scaling.
#   bash bench/loader.sh [WORKDIR] [BATCHES]      (after bash setup.sh)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=${1:-out/bench-loader}
batches=${2:-60}
bin=build/bin
mkdir -p "$work"
[ -f "$work/synth/manifest.json" ] || $bin/cvml-synth -o "$work/synth" --parts world,robotcar,vigor --size small \
  --ground-size 1280 960 --panorama-width 2048 --quiet --threads 2
root=$work/synth/robotcar
map=$work/synth/world/satellite.tif
vroot=$work/synth/vigor
vsplit=$vroot/splits/NewYork/pano_label_balanced__corrected.txt
# The peer cuts the patches cvml's epoch 0 cuts: cvml-sample's train-mode manifest (seed 42 =
# the loader dataset's default sampler seed), 512 px.
rm -rf "$work/m" && $bin/cvml-sample --split robotcar --root "$root" --map "$map" --splits training --mode train \
  --resize 512 --edge pad --dry-run --seed 42 -o "$work/m" --quiet
/usr/bin/python3 - "$work" <<'PY'
import csv, sys
work = sys.argv[1]
with open(work + "/patches.csv", "w") as out:
    for r in csv.DictReader(open(f"{work}/m/training/manifest.csv")):
        out.write(",".join([r["ground"]] + [r[k] for k in ("m00", "m01", "m02", "m10", "m11", "m12", "cam_x", "cam_y")]) + "\n")
PY
results=()
for ds in robotcar vigor; do
  src=$map; [ $ds = vigor ] && src=$vsplit
  r=$root; [ $ds = vigor ] && r=$vroot
  for w in 1 2; do
    for st in float32 uint8; do
      results+=("$($bin/cvml-bench-loader $ds "$r" "$src" $w $st "$batches")")
      echo "${results[-1]}"
    done
    results+=("$(/usr/bin/python3 bench/loader/peer.py $ds "$r" "$src" "$work/patches.csv" $w "$batches")")
    echo "${results[-1]}"
  done
  # The machine's own ceiling for 2x: two independent single-worker loaders at the same time.
  $bin/cvml-bench-loader $ds "$r" "$src" 1 float32 "$batches" > "$work/concurrent-a.json" &
  $bin/cvml-bench-loader $ds "$r" "$src" 1 float32 "$batches" > "$work/concurrent-b.json"
  wait
  for x in a b; do
    results+=("$(sed "s/\"side\": \"cvml\"/\"side\": \"concurrent-$x\"/" "$work/concurrent-$x.json")")
    echo "${results[-1]}"
  done
done
/usr/bin/python3 - "${results[@]}" <<'PY'
import json, sys
rows = [json.loads(a) for a in sys.argv[1:]]
def rate(ds, side, w, st=None):
    for r in rows:
        if r["dataset"] == ds and r["side"] == side and r["workers"] == w and (st is None or r.get("storage") == st):
            return r["samples_per_s"]
for ds in ("robotcar", "vigor"):
    p2 = rate(ds, "pytorch", 2)
    out = {"dataset": ds}
    for st in ("float32", "uint8"):
        c1, c2 = rate(ds, "cvml", 1, st), rate(ds, "cvml", 2, st)
        out[f"ratio_vs_peer_W2_{st}"] = round(c2 / p2, 2)
        out[f"ratio_vs_peer_W1_{st}"] = round(c1 / rate(ds, "pytorch", 1), 2)
        out[f"scaling_of_ideal_{st}"] = round(c2 / (2 * c1), 2)
    # Two independent 1-worker loaders at once: what 2 cores give this workload at all.
    both = rate(ds, "concurrent-a", 1) + rate(ds, "concurrent-b", 1)
    out["machine_ceiling_of_ideal"] = round(both / (2 * rate(ds, "cvml", 1, "float32")), 2)
    out["W2_float32_of_machine_ceiling"] = round(rate(ds, "cvml", 2, "float32") / both, 2)
    out["goal"] = ">= 1.5x the peer at W = 2, >= 0.90 of ideal scaling"
    print(json.dumps(out))
PY
