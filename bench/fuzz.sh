#!/usr/bin/env bash
# Fuzzing every parser (issue: reliability): the libFuzzer targets of tests/fuzz, built with
# clang-14 + ASan + UBSan (-DCVML_FUZZ=ON in build-fuzz/), each run from its seed corpus
# (tests/fuzz/corpus/<target>/) until --runs executions or --seconds, whichever comes first. Prints
# per target: executions, executions/s, coverage (edges), corpus size, crashes (any input that ends
# in something other than cvml::Error, a sanitizer report, a > --timeout s hang or > 2 GB RSS).
# Exits 1 when anything crashed; the reproducer is in build-fuzz/crashes/ (run the target on it).
# Not a test; run by hand:
#   bash bench/fuzz.sh                     # 10^6 runs or 120 s per target
#   bash bench/fuzz.sh --seconds 600 gpx   # one target, longer
#   bash bench/fuzz.sh --runs 10000 --seed 1  # reproducible (what CI runs): the same inputs every time
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
runs=1000000
seconds=120
timeout=10
seed=0  # 0: libFuzzer picks one (a new exploration every run)
targets=()
while (($#)); do
  case "$1" in
    --runs) runs="$2"; shift ;;
    --seconds) seconds="$2"; shift ;;
    --timeout) timeout="$2"; shift ;;
    --seed) seed="$2"; shift ;;
    -h|--help) sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) echo "fuzz: unknown option $1" >&2; exit 2 ;;
    *) targets+=("$1") ;;
  esac
  shift
done
command -v clang++-14 >/dev/null || { echo "fuzz: clang++-14 is missing (apt-get install clang-14 libclang-rt-14-dev)" >&2; exit 1; }
all=(poses_csv gpx npy robotcar vigor decode stitch_tile stitch_names stitch_index stitch_gcp manifest)
((${#targets[@]})) || targets=("${all[@]}")
if [ ! -f build-fuzz/build.ninja ]; then
  cmake -S . -B build-fuzz -G Ninja -DCMAKE_CXX_COMPILER=clang++-14 -DCVML_FUZZ=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo >/dev/null
fi
cmake --build build-fuzz --target cvml_fuzz -j "$(nproc)" >/dev/null
mkdir -p build-fuzz/corpus build-fuzz/crashes build-fuzz/logs
printf "%-14s %12s %9s %8s %12s %8s\n" target executions exec/s edges corpus crashes
failed=0
for t in "${targets[@]}"; do
  bin="build-fuzz/bin/cvml_fuzz_$t"
  [ -x "$bin" ] || { echo "fuzz: no target $t (one of: ${all[*]})" >&2; exit 2; }
  work="build-fuzz/corpus/$t"
  mkdir -p "$work"
  cp -n "tests/fuzz/corpus/$t/"* "$work/" 2>/dev/null || true
  log="build-fuzz/logs/$t.log"
  before=$(find build-fuzz/crashes -name "$t-*" | wc -l)
  rc=0
  ASAN_OPTIONS=detect_leaks=1 "$bin" "$work" -runs="$runs" -max_total_time="$seconds" -timeout="$timeout" -seed="$seed" \
    -rss_limit_mb=2048 -print_final_stats=1 -artifact_prefix="build-fuzz/crashes/$t-" >"$log" 2>&1 || rc=$?
  crashes=$(( $(find build-fuzz/crashes -name "$t-*" | wc -l) - before ))
  ((rc == 0)) || ((crashes > 0)) || crashes=1  # a failure without an artifact still counts
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  speed=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  edges=$(grep -oE 'cov: [0-9]+' "$log" | tail -1 | cut -d' ' -f2)
  corpus=$(find "$work" -type f | wc -l)
  printf "%-14s %12s %9s %8s %12s %8s\n" "$t" "${execs:-?}" "${speed:-?}" "${edges:-?}" "$corpus" "$crashes"
  ((crashes == 0)) || { failed=1; grep -m3 -E "ERROR|cvml-fuzz|SUMMARY" "$log" >&2 || true; }
done
exit $failed
