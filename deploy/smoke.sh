#!/usr/bin/env bash
# Smoke test of the distributed mode in containers: a learner and two actors under
# docker-compose train one experiment while the test kills an actor, cuts the other off the
# network for a few seconds, and stops and restarts the learner; the experiment must keep
# progressing through each of these and finish.
#
# Usage: deploy/smoke.sh   (from anywhere; run by .ci/run after `cargo build --bins --locked`)
# Prints "SKIP: no Docker Engine" and exits 0 where no Docker Engine answers.
#
# Environment (all optional):
#   SMOKE_BIN_DIR          where learner, actor and etmapg are (default target/debug)
#   SMOKE_CONFIG           the experiment's config (default configs/matrix_game/et_ippo.toml)
#   SMOKE_ENV_STEPS        its train.total_env_steps (default 500000: a minute or two here);
#                          it must outlast the disruptions, or the test says so and fails
#   SMOKE_SETS             more KEY=VALUE overrides for the submission, space-separated
#   SMOKE_PORT             host port for the learner (default: a free one on 127.0.0.1)
#   SMOKE_TIMEOUT          seconds allowed to each wait (default 180)
#   SMOKE_DONE_TIMEOUT     seconds allowed for the experiment to finish (default 900)
#   SMOKE_PARTITION_SECONDS how long the actor stays disconnected (default 5)
set -euo pipefail

deploy_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo_root=$(dirname "$deploy_dir")
cd "$repo_root"

if ! docker info >/dev/null 2>&1; then
  echo "SKIP: no Docker Engine"
  exit 0
fi

bin_dir=${SMOKE_BIN_DIR:-target/debug}
config=${SMOKE_CONFIG:-configs/matrix_game/et_ippo.toml}
env_steps_budget=${SMOKE_ENV_STEPS:-500000}
read -r -a extra_sets <<<"${SMOKE_SETS:-}"
wait_seconds=${SMOKE_TIMEOUT:-180}
done_seconds=${SMOKE_DONE_TIMEOUT:-900}
partition_seconds=${SMOKE_PARTITION_SECONDS:-5}
project="etmapg-smoke"
actor_count=2
etmapg=$bin_dir/etmapg

compose() { docker-compose --ansi never -p "$project" -f "$deploy_dir/compose.yaml" "$@"; }

work_dir=$(mktemp -d "${TMPDIR:-/tmp}/etmapg-smoke.XXXXXX")

passed=0
cleanup() {
  local rc=$?
  trap - EXIT INT TERM
  if ((rc != 0)); then
    echo "# containers and their logs at the failure:"
    compose ps || true
    compose logs --no-color --tail=200 || true
  fi
  compose down -v --remove-orphans >/dev/null 2>&1 || true
  rm -rf "$work_dir"
  echo "smoke: $passed passed, $((rc == 0 ? 0 : 1)) failed"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# compose.yaml reads these, set here so neither the caller's environment nor deploy/.env changes
# what is tested: a fresh random token in an env file of our own (a developer's
# deploy/etmapg.env is left alone), a free port on loopback, the images built below.
export ETMAPG_BIND=127.0.0.1 ETMAPG_LEARNER_IMAGE=etmapg-learner:local ETMAPG_ACTOR_IMAGE=etmapg-actor:local
export LEARNER_IMAGE=$ETMAPG_LEARNER_IMAGE ACTOR_IMAGE=$ETMAPG_ACTOR_IMAGE # for build-images.sh
export ETMAPG_ENV_FILE=$work_dir/etmapg.env
ETMAPG_TOKEN=$(python3 -c 'import secrets; print(secrets.token_hex(32))')
export ETMAPG_TOKEN # the host's etmapg CLI reads it too
printf 'ETMAPG_TOKEN=%s\n' "$ETMAPG_TOKEN" >"$ETMAPG_ENV_FILE"
ETMAPG_PORT=${SMOKE_PORT:-$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}
export ETMAPG_PORT
learner_url=http://127.0.0.1:$ETMAPG_PORT
ETMAPG_METRICS_PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
export ETMAPG_METRICS_PORT

ok() {
  echo "ok - $*"
  passed=$((passed + 1))
}
fail() {
  echo "FAIL - $*"
  exit 1
}

# The experiment as the learner reports it, in state / env_steps / sessions; returns 1 when the
# learner does not answer (it may be restarting). A failed or cancelled experiment ends the test.
experiment=
last_seen="nothing yet"
state=unknown
env_steps=0
sessions=0
poll_status() {
  local line
  line=$(timeout 20 "$etmapg" status "$experiment" --learner "$learner_url" --json 2>/dev/null |
    python3 -c '
import json, sys
status = json.load(sys.stdin)
sessions = status["sessions"]
if isinstance(sessions, list):
    sessions = len(sessions)
print(status["state"], int(status["env_steps"]), int(sessions))
' 2>/dev/null) || {
    last_seen="no answer to etmapg status $experiment"
    return 1
  }
  read -r state env_steps sessions <<<"$line"
  last_seen="state=$state env_steps=$env_steps sessions=$sessions"
  case $state in
    failed | cancelled) fail "experiment $experiment is $state" ;;
  esac
}

# Conditions for wait_for.
learner_healthy() {
  local health
  health=$(docker inspect -f '{{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{end}}' "$learner_id")
  last_seen="container ${health% *}, health ${health#* }"
  [[ $health == "running healthy" ]]
}
env_steps_above() {
  poll_status || return 1
  if [[ $state == "done" ]]; then
    fail "experiment finished at $env_steps env steps before this check; raise SMOKE_ENV_STEPS"
  fi
  [[ $state == running ]] && ((env_steps > $1))
}
sessions_at_least() {
  poll_status && ((sessions >= $1))
}
experiment_done() {
  poll_status && [[ $state == "done" ]]
}

# wait_for SECONDS WHAT CONDITION [ARG...]: checks the condition every 2 s; "ok - WHAT" once it
# holds, "FAIL - WHAT" when it has not after SECONDS.
wait_for() {
  local seconds=$1 what=$2
  shift 2
  local deadline=$((SECONDS + seconds))
  until "$@"; do
    if ((SECONDS >= deadline)); then
      fail "$what (not within ${seconds}s; last seen: $last_seen)"
    fi
    sleep 2
  done
  ok "$what"
}

# quietly COMMAND...: runs it with its output kept aside, shown only when it fails.
quietly() {
  "$@" >"$work_dir/command.log" 2>&1 || {
    cat "$work_dir/command.log"
    return 1
  }
}

exit_code() { docker inspect -f '{{.State.ExitCode}}' "$1"; }

for binary in learner actor etmapg; do
  [[ -x $bin_dir/$binary ]] || fail "$bin_dir/$binary is missing (cargo build --bins --locked)"
done
[[ -f $config ]] || fail "config $config not found"

quietly "$deploy_dir/build-images.sh" "$bin_dir" || fail "build the images"
ok "images etmapg-learner:local and etmapg-actor:local built from $bin_dir"

compose down -v --remove-orphans >/dev/null 2>&1 || true
quietly compose up -d --scale actor=$actor_count || fail "docker-compose up"
learner_id=$(compose ps -q learner)
mapfile -t actor_ids < <(compose ps -q actor)
((${#actor_ids[@]} == actor_count)) || fail "$actor_count actor containers (found ${#actor_ids[@]})"
ok "compose project $project up: 1 learner, $actor_count actors, learner on $learner_url"

wait_for "$wait_seconds" "learner is healthy" learner_healthy

submit_args=(--set "train.total_env_steps=$env_steps_budget")
for key_value in "${extra_sets[@]}"; do
  submit_args+=(--set "$key_value")
done
submit_output=$(timeout 120 "$etmapg" submit "$config" --learner "$learner_url" "${submit_args[@]}") ||
  fail "etmapg submit $config"
experiment=$(tail -n 1 <<<"$submit_output")
[[ -n $experiment ]] || fail "etmapg submit printed no experiment id"
ok "submitted $config ($env_steps_budget env steps) as experiment $experiment"

wait_for "$wait_seconds" "training started (env_steps > 0)" env_steps_above 0
wait_for "$wait_seconds" "$actor_count actor sessions are live" sessions_at_least $actor_count
seen=$env_steps
wait_for "$wait_seconds" "env_steps grow past $seen" env_steps_above "$seen"

# docker kill counts as a manual stop: the restart policy leaves this actor down, so while the
# other one is cut off below no actor works, and progress afterwards is the reconnected one's.
docker kill "${actor_ids[0]}" >/dev/null || fail "docker kill actor ${actor_ids[0]}"
ok "killed actor ${actor_ids[0]:0:12}"
poll_status || true
seen=$env_steps
wait_for "$wait_seconds" "progress with one actor killed: env_steps past $seen" env_steps_above "$seen"

partitioned=${actor_ids[1]}
network=$(docker inspect -f '{{range $name, $_ := .NetworkSettings.Networks}}{{$name}}{{"\n"}}{{end}}' "$partitioned" | head -n 1)
[[ -n $network ]] || fail "find the network of actor ${partitioned:0:12}"
docker network disconnect "$network" "$partitioned" || fail "disconnect actor ${partitioned:0:12} from $network"
ok "disconnected actor ${partitioned:0:12} from $network for ${partition_seconds}s"
sleep "$partition_seconds"
poll_status || true
seen=$env_steps
docker network connect "$network" "$partitioned" || fail "reconnect actor ${partitioned:0:12} to $network"
ok "reconnected actor ${partitioned:0:12}"
wait_for "$wait_seconds" "progress after the partition: env_steps past $seen" env_steps_above "$seen"

poll_status || true
seen=$env_steps
quietly compose stop -t 60 learner || fail "docker-compose stop learner"
learner_exit=$(exit_code "$learner_id")
[[ $learner_exit == 0 ]] || fail "learner exits 0 on SIGTERM (exit code $learner_exit)"
ok "learner exited 0 on SIGTERM (stopped at about $seen env steps)"
quietly compose start learner || fail "docker-compose start learner"
wait_for "$wait_seconds" "learner is healthy again" learner_healthy
wait_for "$wait_seconds" "experiment resumed after the restart: running, env_steps past $seen" env_steps_above "$seen"

wait_for "$done_seconds" "experiment $experiment is done" experiment_done
echo "# finished at $env_steps env steps"

docker cp "$learner_id:/data/experiments/$experiment" "$work_dir/results" >/dev/null ||
  fail "copy /data/experiments/$experiment out of the learner"
mapfile -t summaries < <(find "$work_dir/results" -name summary.json)
((${#summaries[@]} > 0)) || fail "summary.json in the learner's volume"
for summary in "${summaries[@]}"; do
  python3 -c 'import json, sys; json.load(open(sys.argv[1]))' "$summary" ||
    fail "${summary#"$work_dir/results/"} is valid JSON"
done
ok "summary.json in the learner's volume (${#summaries[@]} seed(s)), valid JSON"

done_series="etmapg_experiment_state{experiment=\"$experiment\",state=\"done\"} 1"
python3 - "http://127.0.0.1:$ETMAPG_METRICS_PORT/metrics" "$done_series" <<'PY' ||
import sys, urllib.request
text = urllib.request.urlopen(sys.argv[1], timeout=10).read().decode()
sys.exit(0 if sys.argv[2] in text.splitlines() else 1)
PY
  fail "the learner's /metrics shows $experiment done"
ok "the learner's /metrics shows $experiment done"

quietly compose stop -t 60 || fail "docker-compose stop"
for container in "$learner_id" "${actor_ids[@]:1}"; do
  code=$(exit_code "$container")
  [[ $code == 0 ]] || fail "container ${container:0:12} exits 0 on SIGTERM (exit code $code)"
done
ok "learner and remaining actors exited 0 on SIGTERM"
