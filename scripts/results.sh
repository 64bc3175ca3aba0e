#!/usr/bin/env bash
# Trains the sweeps behind docs/RESULTS.md and regenerates it.
#
#   scripts/results.sh [--jobs N] [--report-only] [SWEEP...]
#
# SWEEPs are names of files in configs/sweeps/ (default: all of them). Each sweep trains into
# runs/sweeps/<name>/ (checkpoints, full metrics, plots, logs: not committed) and leaves each
# finished run's record (resolved config.toml, summary.json, eval_trace.json, metrics.csv thinned
# to 500 rows with the last 10 updates whole) under results/<name>/, which is committed, with the
# sweep's tables and chart (sweep.md, sweep.csv, pareto.svg). A run whose record exists is not
# trained again and an unfinished one continues from its checkpoint, so the script resumes where it
# stopped. N runs go in parallel (default 2).
# The holding and long_budget sweeps' runs with a learned trigger are also evaluated deciding at
# every step (`etmapg eval --every-step`), into every_step.json beside their records, and the AET
# runs of the hidden_others and hidden_anonymous sweeps and the every_step sweep's AET runs without
# the share with every agent hearing only itself (`etmapg eval --set trigger.comm_graph=none`: how
# much the policy depends on the messages), into no_messages.json. The hidden_others sweep's ET-IPPO
# and AET-IPPO at their configs' settings are also evaluated deciding at every step
# (every_step.json) and with their trigger's firing probability never under 0.2 (`--set
# trigger.fire_floor=0.2`: do their agents at rest stay there when asked again?), into
# fire_floor.json.
# --report-only trains nothing: it rebuilds the sweep tables, docs/RESULTS.md and the README's
# summary of the results from the records.
set -euo pipefail
cd "$(dirname "$0")/.."
jobs=2
report_only=()
while [ $# -gt 0 ]; do
  case "$1" in
    --jobs) jobs=$2; shift 2 ;;
    --report-only) report_only=(--report-only); shift ;;
    -*) echo "unknown option $1" >&2; exit 2 ;;
    *) break ;;
  esac
done
sweeps=("$@")
if [ ${#sweeps[@]} -eq 0 ]; then
  for file in configs/sweeps/*.toml; do sweeps+=("$(basename "$file" .toml)"); done
fi

cargo build --release -p etmapg
# The sweep starts each run from its own binary: a copy, so that rebuilding the tree while it
# trains cannot change the code of the runs still to come.
bin=$(mktemp -d)/etmapg
cp target/release/etmapg "$bin"
# evaluate_records SWEEP POINTS FILE ARGS...: `etmapg eval RUN ARGS` of each of the sweep's runs
# under POINTS (a glob of VARIANT/POINT) with a trigger (not `mode = "always"`) whose record has
# no FILE yet, written to FILE beside the record.
evaluate_records() {
  local sweep=$1 points=$2 out=$3 record
  shift 3
  for record in "results/$sweep"/$points/seed*/; do
    [ -f "$record/config.toml" ] || continue
    grep -q '^mode = "always"' "$record/config.toml" && continue
    [ -f "$record/$out" ] && continue
    local run="runs/sweeps/$sweep/${record#results/"$sweep"/}"
    if [ ! -f "$run/checkpoints/state.json" ]; then
      echo "warning: no checkpoint in $run: $record gets no $out (train the run again to make it)" >&2
      continue
    fi
    "$bin" eval "$run" "$@" --out "$record/$out" > /dev/null
  done
}

for name in "${sweeps[@]}"; do
  file="configs/sweeps/$name.toml"
  [ -f "$file" ] || { echo "no sweep $file" >&2; exit 2; }
  "$bin" sweep "$file" --jobs "$jobs" --out "runs/sweeps/$name" --record "results/$name" \
    "${report_only[@]}" > /dev/null
  [ ${#report_only[@]} -eq 0 ] || continue
  # The evaluations beside the records (header), with each run's own seed and episodes.
  case "$name" in
    holding) evaluate_records holding '*/*' every_step.json --every-step ;;
    long_budget) evaluate_records long_budget '*/*' every_step.json --every-step ;;
    hidden_others | hidden_anonymous)
      evaluate_records "$name" 'aet_ippo*/*' no_messages.json --set trigger.comm_graph=none
      if [ "$name" = hidden_others ]; then
        evaluate_records "$name" '*/default' every_step.json --every-step
        evaluate_records "$name" '*/default' fire_floor.json --set trigger.fire_floor=0.2
      fi
      ;;
    every_step)
      evaluate_records every_step aet_ippo/every_step_share=0 no_messages.json \
        --set trigger.comm_graph=none
      ;;
  esac
done
# Through a temporary file, so that a report that fails leaves docs/RESULTS.md as it was.
python3 scripts/results_report.py > docs/RESULTS.md.new
mv docs/RESULTS.md.new docs/RESULTS.md
echo "wrote docs/RESULTS.md"
python3 scripts/results_report.py --readme
