#!/usr/bin/env bash
# The main job on built-in data (no download): a synthetic city with known truth, then every cvml
# tool on it, from raw satellite tiles to a trained and evaluated model, in out/demo/. Run
# `bash setup.sh` first (README's first command does).
#
#   bash demo.sh                 # reuses every stage whose inputs are unchanged
#   bash demo.sh --fresh         # recomputes every stage
#   bash demo.sh --size tiny     # the smallest pipeline (what the tests run)
#   bash demo.sh --out DIR       # somewhere else than out/demo
#   bash demo.sh --check         # exit 1 unless the model beats centre-only (what CI runs)
#
# Stages and reuse: each stage's output has a key in OUT/.stages/<stage>.key -- the sha256 of its
# command line and of its inputs' contents (the manifests cvml-synth and cvml-split write, which
# hold the sha256 of every file, or the input files themselves). A stage whose key matches is
# reused. A killed run resumes from the last complete stage; training resumes from its last
# checkpoint (cvml-train --resume).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

fresh=0
check=0
size=small
out=out/demo
while (($#)); do
  case "$1" in
    --fresh) fresh=1 ;;
    --check) check=1 ;;
    --size) size="$2"; shift ;;
    --out) out="$2"; shift ;;
    -h|--help) sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "demo: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done
bin="${CVML_BIN:-build/bin}"  # the tools (a test may point elsewhere)
threads=$(nproc)
for t in cvml-synth cvml-stitch cvml-sample cvml-split cvml-train cvml-eval; do
  [ -x "$bin/$t" ] || { echo "demo: $bin/$t is missing: run 'bash setup.sh' first" >&2; exit 1; }
done

# Sizes. small: the README's demo (about 6 minutes on 2 cores); tiny: the pipeline's smallest run.
case "$size" in
  small) epochs=60 cvr_epochs=30 ckpt=100 val_batches=0 eval_max=0 orient_max=0 minutes=6 ;;
  tiny)  epochs=2  cvr_epochs=1  ckpt=4   val_batches=2 eval_max=16 orient_max=4 minutes=2 ;;
  *) echo "demo: --size must be small or tiny" >&2; exit 2 ;;
esac
mkdir -p "$out/.stages"
echo "demo: $size pipeline into $out/ -- about $((minutes * 2 / (threads < 2 ? 1 : (threads > 4 ? 4 : threads)))) minutes on $threads cores" \
     "(stages whose inputs are unchanged are reused; --fresh recomputes)"
t_start=$SECONDS

# The content key of an input: a folder by its manifest.json (cvml-synth, cvml-split) or by every
# file in it; a file by itself.
hash_input() {
  local p="$1"
  if [ -d "$p" ]; then
    if [ -f "$p/manifest.json" ]; then sha256sum "$p/manifest.json"
    else (cd "$p" && find . -type f ! -name '*.key' -print0 | LC_ALL=C sort -z | xargs -0 -r sha256sum)
    fi
  elif [ -e "$p" ]; then sha256sum "$p"
  else echo "missing $p"
  fi | sed 's/ .*//'
}

# stage NAME OUTPUT [INPUT...] -- COMMAND...: runs COMMAND unless OUTPUT exists with the same key.
stage() {
  local name="$1" output="$2"; shift 2
  local inputs=()
  while [ "$1" != "--" ]; do inputs+=("$1"); shift; done
  shift
  local key
  key=$({ printf '%q ' "$@"; echo; for i in "${inputs[@]}"; do hash_input "$i"; done; } | sha256sum | cut -d' ' -f1)
  local keyfile="$out/.stages/$name.key"
  if ((!fresh)) && [ -e "$output" ] && [ -f "$keyfile" ] && [ "$(cat "$keyfile")" = "$key" ]; then
    echo "== $name: reused ($output; inputs unchanged)"
    return 0
  fi
  echo "== $name"
  echo "   re-run alone: $(printf '%q ' "$@")"
  rm -f "$keyfile"
  local t0=$SECONDS
  "$@"
  echo "$key" > "$keyfile"
  echo "   $name: $((SECONDS - t0)) s"
}

# train NAME RUN CONFIG [INPUT...] -- [--set ...]: cvml-train, resumed from its checkpoint when a
# previous demo with the same key was interrupted.
train_stage() {
  local name="$1" run="$2" config="$3"; shift 3
  local inputs=()
  while [ "$1" != "--" ]; do inputs+=("$1"); shift; done
  shift
  local cmd=("$bin/cvml-train" --config "$config" "$@" --threads "$threads" -o "$run")
  local key
  key=$({ printf '%q ' "${cmd[@]}"; echo; hash_input "$config"; for i in "${inputs[@]}"; do hash_input "$i"; done; } | sha256sum | cut -d' ' -f1)
  local keyfile="$out/.stages/$name.key" started="$out/.stages/$name.started"
  if ((!fresh)) && [ -f "$run/last_weights.pt" ] && [ -f "$keyfile" ] && [ "$(cat "$keyfile")" = "$key" ]; then
    echo "== $name: reused ($run; inputs unchanged)"
    return 0
  fi
  echo "== $name"
  local t0=$SECONDS
  if ((!fresh)) && [ -f "$run/checkpoint.pt" ] && [ -f "$started" ] && [ "$(cat "$started")" = "$key" ]; then
    echo "   resuming the interrupted run from its checkpoint"
    echo "   re-run alone: $(printf '%q ' "$bin/cvml-train" -o "$run" --resume)"
    "$bin/cvml-train" -o "$run" --resume --threads "$threads"
  else
    echo "   re-run alone: $(printf '%q ' "${cmd[@]}") --overwrite"
    rm -f "$keyfile"
    echo "$key" > "$started"
    [ -e "$run" ] && rm -rf "$run"
    "${cmd[@]}"
  fi
  echo "$key" > "$keyfile"
  rm -f "$started"
  echo "   $name: $((SECONDS - t0)) s"
}

synth="$out/synth"
stage synth "$synth" -- \
  "$bin/cvml-synth" -o "$synth" --size small --seed 1 --misregister 2 --threads "$threads" --overwrite

stage stitch "$out/oxford.tif" "$synth" -- \
  "$bin/cvml-stitch" "$synth/tiles/utm-en" --pattern utm-en --src-crs EPSG:32630 --zoom 20 --register \
  -o "$out/oxford.tif" --threads "$threads" --overwrite

stage sample "$out/patches" "$synth" -- \
  "$bin/cvml-sample" --split robotcar --root "$synth/robotcar" --map "$synth/world/satellite.tif" \
  --resize 512 -o "$out/patches" --threads "$threads" --overwrite

stage split-vigor "$out/vigor_splits" "$synth" -- \
  "$bin/cvml-split" vigor --root "$synth/vigor" --check-images --samples all -o "$out/vigor_splits" --overwrite
"$bin/cvml-split" verify "$out/vigor_splits/manifest.json"

dates=($(ls "$synth/robotcar/traversals" | sed 's/\.csv$//' | sort))
stage split-robotcar "$out/robotcar_lists" "$synth" -- \
  "$bin/cvml-split" robotcar --traversals "$synth/robotcar/traversals" \
  --role "${dates[0]}=training" --role "${dates[1]}=training" --role "${dates[2]}=validation" \
  --role "${dates[3]}=test" --role "${dates[4]}=test" --role "${dates[5]}=test" -o "$out/robotcar_lists" --overwrite

stage split-excerpt "$out/vigor_excerpt_splits" tests/data/vigor -- \
  "$bin/cvml-split" vigor --root tests/data/vigor --cities NewYork,Seattle,Chicago --compat seed \
  -o "$out/vigor_excerpt_splits" --overwrite

# Training: the paper's network and the CVR baseline on the RobotCar traversals, patches cut
# online from the stitched mosaic.
data_sets=(--set "data.root=\"$synth/robotcar\"" --set "data.map=\"$out/oxford.tif\"" --set "train.val_batches=$val_batches"
           --set "train.checkpoint_every=$ckpt")
train_stage train "$out/run" train/configs/demo_robotcar.toml "$out/oxford.tif" "$synth" -- "${data_sets[@]}" \
  --set "train.epochs=$epochs"
train_stage train-cvr "$out/run_cvr" train/configs/demo_robotcar.toml "$out/oxford.tif" "$synth" -- "${data_sets[@]}" \
  --set 'model.arch="cvr"' --set "train.epochs=$cvr_epochs"

stage eval "$out/report" "$out/run/best_weights.pt" "$out/run/metrics_epochs.csv" "$out/run_cvr/best_weights.pt" \
  "$out/run_cvr/metrics_epochs.csv" -- \
  "$bin/cvml-eval" "$out/run" --cvr "$out/run_cvr" --split test1 --split test2 --split test3 --max-samples "$eval_max" \
  --orientation --orientation-samples "$orient_max" --geotiff --threads "$threads" -o "$out/report" --overwrite

echo
echo "demo: done in $((SECONDS - t_start)) s; the report is $out/report/report.md"
# The summary table, from the report's metrics.csv (the numbers report.md shows): the mean over the
# three test traversals, and the sign test on the first.
awk -F, '
  $1 == "splits" && $2 == "positives" { v[$3 "|" $4] = $5 }
  $1 == "test1" && $2 == "positives" { t[$3 "|" $4] = $5 }
  END {
    printf "\nmean over the test traversals (the report has each, with std)\n"
    printf "%-12s %10s %10s %14s\n", "method", "median m", "mean m", "mean prob@GT"
    n = split("ours cvr centre", m, " ")
    split("ours CVR centre-only", title, " ")
    for (i = 1; i <= n; ++i)
      printf "%-12s %10s %10s %14s\n", title[i], v[m[i] "|median_m_mean"], v[m[i] "|mean_m_mean"], v[m[i] "|mean_prob_gt_mean"]
    printf "%-12s %10s %10s %14s\n", "uniform", "", "", t["uniform|prob_gt"]
    printf "\ntest1: ours is closer than centre-only on %s of %s samples (one-sided sign test p = %s)\n",
           t["ours|wins_vs_centre"], t["ours|pairs_vs_centre"], t["ours|sign_test_p"]
  }' "$out/report/metrics.csv"

# The verdict, always printed; with --check it is the exit status. The trained model must beat
# centre-only: a lower median error averaged over the test traversals, and on test1 a one-sided
# sign test against centre-only with p < 0.01. The numbers printed above must be report.md's.
verdict=$(awk -F, '
  $1 == "splits" && $2 == "positives" { v[$3 "|" $4] = $5 }
  $1 == "test1" && $2 == "positives" { t[$3 "|" $4] = $5 }
  END {
    ok = (v["ours|median_m_mean"] + 0 < v["centre|median_m_mean"] + 0) && (t["ours|sign_test_p"] + 0 < 0.01)
    printf "%s ours %s m vs centre-only %s m (median, mean over the test traversals); test1 sign test p = %s\n",
           ok ? "ok" : "FAILED", v["ours|median_m_mean"], v["centre|median_m_mean"], t["ours|sign_test_p"]
  }' "$out/report/metrics.csv")
for value in $(awk -F, '$1 == "test1" && $2 == "positives" && ($4 == "median_m" || $4 == "mean_m") { print $5 }' \
                 "$out/report/metrics.csv"); do
  grep -qF -- "$value" "$out/report/report.md" || verdict="FAILED report.md lacks metrics.csv's value $value"
done
echo
echo "demo: ${verdict}"
if ((check)) && [[ "$verdict" != ok* ]]; then exit 1; fi
