#!/usr/bin/env bash
# bench/train: the training step (forward + backward + Adam) of cvml's network vs a PyTorch eager
# peer of the same model (bench/train/peer.py: same weights, inputs, loss, batch and threads), in
# one run; then the data-stall fraction of cvml-train fed by the real shared-memory loader on a
# cvml-synth VIGOR tree with the real panorama size (2048 x 1024 JPEG).
# Goal (issue cvml-train): <= 1.0x the peer's step time; stall < 2 %.
#   bash bench/train.sh [WORKDIR] [STEPS]      (after bash setup.sh)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=${1:-out/bench-train}
steps=${2:-8}
bin=build/bin
mkdir -p "$work"
results=()
# L N width floor batch: the CPU-sized configuration of README (and bench/learn), and a wider one.
# Three alternating rounds per configuration (this VM's timings vary by ~20 % run to run); the
# ratio of the medians, with the best and worst round's ratio beside it.
# Peer t runs with the process settings cvml-train makes itself (train::tuneCpuRuntime): a PyTorch
# user who tunes malloc and OpenBLAS the same way; peer l also puts weights and inputs
# channels-last (cvml's network runs NHWC on CPU): the worst case for cvml.
tuned=(env MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=1073741824 MALLOC_TOP_PAD_=67108864
       OPENBLAS_NUM_THREADS=1)
for cfg in "128 4 0.125 16 8" "256 8 0.25 16 4"; do
  set -- $cfg
  for round in 1 2 3; do
    c=$($bin/cvml-bench-train "$1" "$2" "$3" "$4" "$5" 2 "$steps" 64 128 cpu "$work/w.pt")
    peer=(/usr/bin/python3 bench/train/peer.py "$work/w.pt" "$1" "$2" "$5" 2 "$steps" 64 128)
    p=$("${peer[@]}")
    t=$("${tuned[@]}" "${peer[@]}")
    l=$("${tuned[@]}" "${peer[@]}" channels_last)
    echo "$c"; echo "$p"; echo "$t"; echo "$l"
    results+=("$c" "$p" "$t" "$l")
  done
done
/usr/bin/python3 - "${results[@]}" <<'PY'
import json, statistics, sys
rows = [json.loads(a) for a in sys.argv[1:]]
med = lambda rs, k="step_s": statistics.median(r[k] for r in rs)
for k in range(0, len(rows), 12):
    cs, ps, ts, ls = (rows[k + i:k + 12:4] for i in range(4))
    ratios = [c["step_s"] / p["step_s"] for c, p in zip(cs, ps)]
    tuned = [c["step_s"] / t["step_s"] for c, t in zip(cs, ts)]
    nhwc = [c["step_s"] / t["step_s"] for c, t in zip(cs, ls)]
    print(json.dumps({"L": cs[0]["L"], "N": cs[0]["N"], "width": cs[0]["width"], "batch": cs[0]["batch"],
                      "cvml_step_s": med(cs), "peer_step_s": med(ps), "peer_tuned_step_s": med(ts),
                      "step_time_vs_peer_median": round(med(cs) / med(ps), 3),
                      "round_ratio_best": round(min(ratios), 3), "round_ratio_worst": round(max(ratios), 3),
                      "step_time_vs_tuned_peer_median": round(med(cs) / med(ts), 3),
                      "tuned_round_ratio_worst": round(max(tuned), 3),
                      "peer_tuned_nhwc_step_s": med(ls),
                      "step_time_vs_tuned_nhwc_peer_median": round(med(cs) / med(ls), 3),
                      "tuned_nhwc_round_ratio_worst": round(max(nhwc), 3),
                      "goal": "<= 1.0"}))
PY
# Data stall: cvml-train on the VIGOR tree of bench/loader (made here if missing).
tree=out/bench-loader/synth
mkdir -p "$(dirname "$tree")"
[ -f "$tree/manifest.json" ] || $bin/cvml-synth -o "$tree" --parts world,robotcar,vigor --size small \
  --ground-size 1280 960 --panorama-width 2048 --quiet --threads 2
cat > "$work/run.toml" <<TOML
[data]
dataset = "vigor"
root = "$tree/vigor"
train = "$tree/vigor/splits/NewYork/pano_label_balanced__corrected.txt"
city = "NewYork"
ground_width = 128
ground_height = 64
workers = 2
[model]
satellite_size = 128
cells = 4
width = 0.125
[train]
epochs = 10
batch_size = 8
lr = 1e-4
threads = 2
TOML
rm -rf "$work/run"
$bin/cvml-train --config "$work/run.toml" -o "$work/run" --progress off 2>&1 | grep "data stall" || true
/usr/bin/python3 - "$work/run/metrics_steps.csv" <<'PY'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
steady = rows[1:]  # the first step includes the workers' start-up
secs = [8 / float(r["samples_per_s"]) for r in steady]
stall = sum(float(r["stall"]) * s for r, s in zip(steady, secs)) / sum(secs)
print({"steps": len(rows), "stall_fraction_after_first_step": round(stall, 4), "goal": "< 0.02"})
PY
