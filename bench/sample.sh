#!/usr/bin/env bash
# bench/sample: cvml's sampler vs the seed-style Python peer (GDAL Python bindings + OpenCV) on the
# same mosaic and the same patches, in one run, at 1 and 2 threads (processes for the peer).
# Goal (issue cvml-sample): >= 4x the peer at one thread, >= 1.8x scaling from one to two threads.
#   bash bench/sample.sh [WORKDIR]      (after bash setup.sh)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=${1:-out/bench-sample}
bin=build/bin
mkdir -p "$work"
[ -f "$work/synth/manifest.json" ] || $bin/cvml-synth -o "$work/synth" --parts world,robotcar --size small --quiet --threads 2
map=$work/synth/world/satellite.tif
root=$work/synth/robotcar
# The patches (centre, rotation) cvml samples, for the peer: from the dry-run manifests.
# (4 epochs: the same poses with 4 seeds, as the C++ side keys them 4 times.)
for s in 1 2 3 4; do
  rm -rf "$work/m$s" && $bin/cvml-sample --split robotcar --root "$root" --map "$map" --mode train --edge pad --dry-run \
    --seed $s -o "$work/m$s" --quiet
done
/usr/bin/python3 - "$work" <<'PY'
import csv, glob, math, sys
work = sys.argv[1]
with open(work + "/patches.csv", "w") as out:
    for split in [f"m{s}/{name}" for s in (1, 2, 3, 4) for name in ("training", "validation", "test1", "test2", "test3")]:
        for r in csv.DictReader(open(f"{work}/{split}/manifest.csv")):
            m = [float(r[k]) for k in ("m00", "m01", "m02", "m10", "m11", "m12")]
            det = m[0] * m[4] - m[1] * m[3]
            # centre = map_from_patch(400, 400); theta from patch_from_map = R(-theta) / k
            px, py = 400 - m[2], 400 - m[5]
            cx, cy = (m[4] * px - m[1] * py) / det, (-m[3] * px + m[0] * py) / det
            out.write(f"{cx},{cy},{math.degrees(math.atan2(m[1], m[0]))}\n")
PY
size=512  # the network input: 800 map px (73.92 m) resized to 512, as the seed
c1=$($bin/cvml-bench-sample "$map" "$root" 1 $size)
c2=$($bin/cvml-bench-sample "$map" "$root" 2 $size)
p1=$(/usr/bin/python3 bench/sample/peer.py "$map" "$work/patches.csv" 1 $size)
p2=$(/usr/bin/python3 bench/sample/peer.py "$map" "$work/patches.csv" 2 $size)
echo "$c1"; echo "$c2"; echo "$p1"; echo "$p2"
/usr/bin/python3 - "$c1" "$c2" "$p1" "$p2" <<'PY'
import json, sys
c1, c2, p1, p2 = (json.loads(a)["patches_per_s"] for a in sys.argv[1:])
print(json.dumps({"ratio_vs_peer_1_thread": round(c1 / p1, 2), "ratio_vs_peer_2_threads": round(c2 / p2, 2),
                  "cvml_scaling_1_to_2": round(c2 / c1, 2), "goal": ">= 4x at 1 thread, >= 1.8x scaling"}))
PY
