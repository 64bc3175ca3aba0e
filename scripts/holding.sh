#!/usr/bin/env bash
# What a learned trigger costs, split into holding and learning: trains configs/sweeps/holding.toml
# (what is missing; records in results/holding/, as scripts/results.sh does) and evaluates every
# finished run with a learned trigger again with every agent deciding at every step
# (`etmapg eval --every-step`, the run's own seed and episodes), into every_step.json beside the
# run's record. docs/RESULTS.md's holding section is built from both (scripts/results_report.py).
#
#   scripts/holding.sh [--jobs N]
set -euo pipefail
cd "$(dirname "$0")/.."
jobs=1
if [ "${1:-}" = "--jobs" ]; then jobs=$2; fi

cargo build --release -p etmapg
bin=$(mktemp -d)/etmapg
cp target/release/etmapg "$bin"
"$bin" sweep configs/sweeps/holding.toml --jobs "$jobs" --out runs/sweeps/holding \
  --record results/holding > /dev/null
for record in results/holding/*/*/seed*/; do
  run="runs/sweeps/holding/${record#results/holding/}"
  # Only a learned trigger holds: an `always` run decides at every step as trained.
  grep -q '^mode = "always"' "$record/config.toml" && continue
  [ -f "$record/every_step.json" ] && continue
  "$bin" eval "$run" --every-step --out "$record/every_step.json" > /dev/null
done
