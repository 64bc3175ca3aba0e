#!/usr/bin/env bash
# Runs the training experiments behind docs/RESULTS.md and regenerates it.
#
#   scripts/results.sh [--lanes N] [--record-only] [GROUP...]
#
# GROUPs: spread, integrator, matrix, sweep (default: all). Each run trains into
# runs/results/<env>/<config>/seed<S>/ (checkpoints, full metrics, plots, log: not committed)
# and, when it finishes, leaves its record in results/<env>/<config>/seed<S>/ (config.toml,
# summary.json and metrics.csv thinned to at most 500 rows, the last one kept), which is
# committed, so that the report survives the machine that trained. A run whose record exists is
# skipped, and a finished run without a record is recorded without training again, so the
# script resumes where it stopped. N runs go in parallel (default 2). --record-only trains
# nothing: it records the finished runs (trained by hand with the same command, or elsewhere) and
# regenerates the report.
#
# `sweep` trains simple_spread configs with other settings: ET-IPPO with IPPO's 4 epochs (3 seeds)
# at other trigger penalties, trigger-entropy coefficients, penalty warm-ups, with value
# normalisation and a larger learning rate, IPPO and AET-IPPO with value normalisation, IPPO with
# ET-IPPO's 8 epochs, AET-IPPO with IPPO's 4 (3 seeds) and at a larger penalty; its records go to
# results/sweeps/simple_spread/<variant>/seed<S>/, one variant per line of the list below (name,
# config, seeds, overrides).
set -euo pipefail
cd "$(dirname "$0")/.."
lanes=2
record_only=0
while [ $# -gt 0 ]; do
  case "$1" in
    --lanes) lanes=$2; shift 2 ;;
    --record-only) record_only=1; shift ;;
    *) break ;;
  esac
done
export record_only
groups=("$@")
[ ${#groups[@]} -gt 0 ] || groups=(spread integrator matrix sweep)

cargo build --release -p etmapg
jobs=()
for group in "${groups[@]}"; do
  case "$group" in
    spread) for c in ippo et_ippo aet_ippo; do for s in 0 1 2; do jobs+=("simple_spread $c $s"); done; done ;;
    integrator) for c in ippo et_ippo aet_ippo et_mappo et_ia2c; do for s in 0 1 2; do jobs+=("single_integrator $c $s"); done; done ;;
    matrix) for c in ippo et_ippo aet_ippo; do for s in 0 1 2; do jobs+=("matrix_game $c $s"); done; done ;;
    sweep) while read -r variant config seeds overrides; do
             for s in ${seeds//,/ }; do jobs+=("simple_spread $config $s $variant $overrides"); done
           done <<'SWEEP'
p0.01_te0.01 et_ippo 0 trigger.penalty=0.01 algo.trigger_ent_coef=0.01 train.epochs=4
p0.03_te0.01 et_ippo 0 trigger.penalty=0.03 algo.trigger_ent_coef=0.01 train.epochs=4
p0.02_te0.001 et_ippo 0 trigger.penalty=0.02 algo.trigger_ent_coef=0.001 train.epochs=4
p0.04_te0.001 et_ippo 0,1,2 trigger.penalty=0.04 algo.trigger_ent_coef=0.001 train.epochs=4
p0.04_te0.001_w0.5 et_ippo 0 trigger.penalty=0.04 algo.trigger_ent_coef=0.001 train.epochs=4 trigger.penalty_warmup=0.5
p0.06_te0.001_w0.5 et_ippo 0 trigger.penalty=0.06 algo.trigger_ent_coef=0.001 train.epochs=4 trigger.penalty_warmup=0.5
p0.04_te0.001_vn et_ippo 0 trigger.penalty=0.04 algo.trigger_ent_coef=0.001 train.epochs=4 algo.value_norm=true
p0.06_te0.001_vn et_ippo 0 trigger.penalty=0.06 algo.trigger_ent_coef=0.001 train.epochs=4 algo.value_norm=true
p0.04_te0.001_lr5e-4 et_ippo 0 trigger.penalty=0.04 algo.trigger_ent_coef=0.001 train.epochs=4 train.lr=5e-4
ippo_vn ippo 0 algo.value_norm=true
aet_ippo_vn aet_ippo 0 algo.value_norm=true train.epochs=4
ippo_ep8 ippo 0 train.epochs=8
aet_ippo_ep4 aet_ippo 0,1,2 train.epochs=4
aet_ippo_p0.05 aet_ippo 0 trigger.penalty=0.05
SWEEP
           ;;
    *) echo "unknown group $group (spread, integrator, matrix, sweep)" >&2; exit 2 ;;
  esac
done

run_one() {
  read -r env config seed variant overrides <<<"$1"
  if [ -n "$variant" ]; then
    out="runs/results/sweeps/$env/$variant/seed$seed"
    record="results/sweeps/$env/$variant/seed$seed"
  else
    out="runs/results/$env/$config/seed$seed"
    record="results/$env/$config/seed$seed"
  fi
  if [ -f "$record/summary.json" ]; then echo "have $record"; return 0; fi
  if [ ! -f "$out/summary.json" ]; then
    if [ "$record_only" = 1 ]; then echo "not run: $out"; return 0; fi
    rm -rf "$out"
    mkdir -p "$(dirname "$out")"
    echo "run  $out"
    sets=(--set "train.seed=$seed")
    for o in $overrides; do sets+=(--set "$o"); done
    target/release/etmapg train "configs/$env/$config.toml" "${sets[@]}" --out "$out" > "$out.log" 2>&1 \
      || { echo "FAILED $out (see $out.log)"; return 1; }
    mv "$out.log" "$out/train.log"
  fi
  mkdir -p "$record"
  cp "$out/config.toml" "$out/summary.json" "$record/"
  # Every k-th row, k chosen for at most 500, and always the header and the last row.
  awk -v n="$(($(wc -l < "$out/metrics.csv") - 1))" \
    'BEGIN { k = int((n + 499) / 500); if (k < 1) k = 1 }
     NR == 1 || (NR - 1) % k == 0 || NR == n + 1' "$out/metrics.csv" > "$record/metrics.csv"
  echo "recorded $record"
}
export -f run_one
mkdir -p runs/results/{simple_spread,single_integrator,matrix_game}/{ippo,et_ippo,aet_ippo,et_mappo,et_ia2c}
printf '%s\n' "${jobs[@]}" | xargs -P "$lanes" -I{} bash -c 'run_one "$@"' _ {}
python3 scripts/results_report.py > docs/RESULTS.md
echo "wrote docs/RESULTS.md"
