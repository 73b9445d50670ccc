#!/usr/bin/env bash
# The learning benchmark (issue: cvml-eval): synthetic VIGOR-style New York (fixed seed) ->
# cvml-split -> cvml-train, the paper's network and CVR with the same time budget -> cvml-eval ->
# the figures against the goals, as ratios measured in this run. Not a test; run by hand:
#   bash bench/learn.sh                    # the full benchmark: 2 x 25 min of training
#   bash bench/learn.sh --minutes 5        # a shorter budget per model
#   bash bench/learn.sh --short            # what CI runs: small data, 4 + 2 min, and it FAILS
#                                          # unless the network beats centre-only (sign test)
# Configuration: bench/learn/config.toml; data: --panoramas (default 9000) in a --area m square.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bin="${CVML_BIN:-build/bin}"
out=out/bench-learn
panoramas=9000
area=800
minutes=25
cvr_minutes=
short=0
p_max=1e-3
while (($#)); do
  case "$1" in
    --short) short=1; panoramas=3000; area=500; minutes=4; cvr_minutes=2 ;;
    --minutes) minutes="$2"; shift ;;
    --panoramas) panoramas="$2"; shift ;;
    --area) area="$2"; shift ;;
    --out) out="$2"; shift ;;
    *) echo "learn: unknown option $1" >&2; exit 2 ;;
  esac
  shift
done
cvr_minutes="${cvr_minutes:-$minutes}"
threads=$(nproc)
mkdir -p "$out"
echo "learn: $panoramas panoramas, $minutes min for the network and $cvr_minutes min for CVR on $threads cores, into $out/"

t0=$SECONDS
key="$panoramas $area $(sha256sum "$bin/cvml-synth" | cut -c1-16)"
if [ ! -f "$out/synth/manifest.json" ] || [ "$(cat "$out/synth.key" 2>/dev/null)" != "$key" ]; then
  "$bin/cvml-synth" -o "$out/synth" --parts vigor --vigor-cities NewYork --vigor-panoramas "$panoramas" \
    --vigor-area "$area" --panorama-width 256 --point-sampling --seed 11 --threads "$threads" --overwrite --quiet
  "$bin/cvml-split" vigor --root "$out/synth/vigor" --cities NewYork -o "$out/splits" --overwrite --quiet
  echo "$key" > "$out/synth.key"
fi
echo "learn: data ready ($((SECONDS - t0)) s)"
splits="$out/splits/same_area"
sets=(--set "data.root=\"$out/synth/vigor\"" --set "data.train=\"$splits/train.txt\"" --set "data.val=\"$splits/val.txt\"")
"$bin/cvml-train" --config bench/learn/config.toml "${sets[@]}" --set "train.time_limit_s=$((minutes * 60))" \
  --threads "$threads" -o "$out/ours" --overwrite --progress off
"$bin/cvml-train" --config bench/learn/config.toml "${sets[@]}" --set 'model.arch="cvr"' \
  --set "train.time_limit_s=$((cvr_minutes * 60))" --threads "$threads" -o "$out/cvr" --overwrite --progress off
eval_max=0
((short)) && eval_max=600
"$bin/cvml-eval" "$out/ours" --cvr "$out/cvr" --split "$splits/test.txt" --orientation --max-samples "$eval_max" \
  --threads "$threads" -o "$out/report" --overwrite --progress off

# The goals (issue: cvml-eval, "The learning benchmark") as ratios from the report's metrics.csv.
awk -F, -v short="$short" -v p_max="$p_max" '
  $1 == "same_area/test" { v[$2 "|" $3 "|" $4] = $5 }
  function g(s, m, k) { return v[s "|" m "|" k] + 0 }
  function goal(name, value, target, ok) {
    printf "  %-58s %10.4g   goal %-8s %s\n", name, value, target, ok ? "met" : "NOT met"
  }
  END {
    om = g("positives", "ours", "median_m"); cm = g("positives", "cvr", "median_m"); zm = g("positives", "centre", "median_m")
    printf "learn: median error: ours %.3f m, CVR %.3f m, centre-only %.3f m (%d test samples)\n", om, cm, zm, g("positives", "ours", "samples")
    goal("median error, ours / CVR", om / cm, "<= 0.5", om / cm <= 0.5)
    goal("median error, ours / centre-only", om / zm, "<= 0.3", om / zm <= 0.3)
    op = g("positives", "ours", "mean_prob_gt"); cp = g("positives", "cvr", "mean_prob_gt")
    goal("mean prob@GT, ours / CVR Gaussian", op / cp, ">= 10", op / cp >= 10)
    goal("top-10 % confident median / overall median", g("positives", "ours", "top10_median_m") / om, "<= 0.5",
         g("positives", "ours", "top10_median_m") / om <= 0.5)
    goal("orientation top-1 accuracy (16 classes)", g("orientation", "ours", "accuracy"), ">= 0.5",
         g("orientation", "ours", "accuracy") >= 0.5)
    p = g("positives", "ours", "sign_test_p")
    printf "learn: ours closer than centre-only on %d of %d samples, one-sided sign test p = %.3g\n",
           g("positives", "ours", "wins_vs_centre"), g("positives", "ours", "pairs_vs_centre"), p
    if (short && !(om < zm && p < p_max)) { print "learn: FAILED: the network does not beat centre-only (p >= " p_max ")"; exit 1 }
  }' "$out/report/metrics.csv"
echo "learn: done in $((SECONDS - t0)) s; report: $out/report/report.md"
