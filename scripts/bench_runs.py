"""Benchmarks of one learner serving a fleet, printed as markdown for docs/BENCHMARKS.md.

1. Runs side by side: a multi-seed matrix_game experiment on a `learner` process with as many
   `actor` processes as seeds, trained one seed after another (`--max-concurrent-runs 1`, every
   actor on the one run) and all seeds at once (`--max-concurrent-runs` = seeds,
   `--max-sessions-per-run 1`): wall time from Submit to done, side by side, and whether every
   seed's metrics are the same in both (they are not expected to be: one seed after another, four
   actors share each run; side by side, one actor serves each, as when trained alone).
2. Actor scaling: one simple_spread experiment on a learner with 1, 2, 4 and 8 actor processes
   of `--envs` instances each: the env steps/s the learner trained, from its summary.
3. A capacity model of one learner, from its costs measured apart (`etmapg bench update`: the
   update per env step; `etmapg bench ingest`; `etmapg bench act` at 4 actors) and the one-actor
   run of 2., set beside the scaling runs and carried on to fleets larger than this machine.

Usage: python3 scripts/bench_runs.py [--bin target/release] [--seeds 4] [--steps N]
       [--spread-steps N] [--envs K]
"""

import argparse
import csv
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time

from machine import describe


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def last_line(cmd, env):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    return out.stdout.strip().splitlines()[-1]


def fleet(bin_dir, work, config, sets, seeds, actors, envs, learner_args):
    """Trains `config` for `seeds` on a fresh learner process with `actors` actor processes;
    returns the seconds from Submit to done and the final status."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = dict(os.environ, ETMAPG_TOKEN=secrets.token_hex(8))
    data = os.path.join(work, f"data-{port}")
    procs = [subprocess.Popen(
        [f"{bin_dir}/learner", "--listen", f"127.0.0.1:{port}", "--data", data, *learner_args],
        env=env, stderr=subprocess.DEVNULL)]
    try:
        for _ in range(100):
            if subprocess.run([f"{bin_dir}/learner", "--health", url], env=env,
                              capture_output=True).returncode == 0:
                break
            time.sleep(0.1)
        for i in range(actors):
            procs.append(subprocess.Popen(
                [f"{bin_dir}/actor", "--learner", url, "--envs", str(envs), "--name", f"a{i}"],
                env=env, stderr=subprocess.DEVNULL))
        overrides = sum((["--set", o] for o in sets), [])
        started = time.monotonic()
        exp = last_line([f"{bin_dir}/etmapg", "submit", config, "--learner", url, *overrides,
                         "--seeds", ",".join(str(s) for s in seeds)], env)
        subprocess.run([f"{bin_dir}/etmapg", "watch", exp, "--learner", url], env=env,
                       check=True, capture_output=True)
        seconds = time.monotonic() - started
        status = json.loads(last_line(
            [f"{bin_dir}/etmapg", "status", exp, "--json", "--learner", url], env))
        return seconds, status
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
        for p in procs:
            p.wait(timeout=60)


def metrics(run_dir):
    """metrics.csv without its timing columns."""
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    return [{k: v for k, v in r.items() if k not in ("wall_s", "env_steps_per_s")} for r in rows]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--bin", default="target/release")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=100_000,
                        help="matrix_game env steps per seed")
    parser.add_argument("--spread-steps", type=int, default=300_000,
                        help="simple_spread env steps of the scaling runs")
    parser.add_argument("--envs", type=int, default=8, help="instances per actor, scaling runs")
    args = parser.parse_args()
    print(describe())
    print()
    print(f"Command: `python3 scripts/bench_runs.py --seeds {args.seeds} --steps {args.steps} "
          f"--spread-steps {args.spread_steps} --envs {args.envs}`")
    print()
    seeds = list(range(args.seeds))
    sets = [f"train.total_env_steps={args.steps}", "train.eval_episodes=20"]
    config = "configs/matrix_game/et_ippo.toml"
    n = len(seeds)
    with tempfile.TemporaryDirectory() as work:
        one_by_one, s1 = fleet(args.bin, work, config, sets, seeds, n, 0,
                               ["--max-concurrent-runs", "1"])
        side, s2 = fleet(args.bin, work, config, sets, seeds, n, 0,
                         ["--max-concurrent-runs", str(n), "--max-sessions-per-run", "1"])
        same = sum(metrics(a) == metrics(b) for a, b in zip(s1["run_dirs"], s2["run_dirs"]))
        print(f"`{config}`, {n} seeds x {args.steps:,} env steps, {n} actor processes:")
        print()
        print("| learner | wall s, Submit to done | speed-up |")
        print("|---|---|---|")
        print(f"| `--max-concurrent-runs 1` (one seed after another, {n} actors on each) | "
              f"{one_by_one:.1f} | 1.00x |")
        print(f"| `--max-concurrent-runs {n} --max-sessions-per-run 1` (side by side, an actor "
              f"each) | {side:.1f} | {one_by_one / side:.2f}x |")
        print()
        print(f"Seeds whose metrics.csv (without timing) is the same in both: {same} of {n}.")
        print()
        print(f"Scaling: `configs/simple_spread/ippo.toml`, {args.spread_steps:,} env steps, "
              f"actors of {args.envs} instances each (`train.num_envs` = 8 x actors, so that "
              f"each update takes one rollout of every actor):")
        print()
        print("| actor processes | env steps/s trained | vs 1 actor | policy lag max |")
        print("|---|---|---|---|")
        base = None
        measured = {}
        for actors in (1, 2, 4, 8):
            spread_sets = [f"train.total_env_steps={args.spread_steps}",
                           "train.eval_episodes=20",
                           f"train.num_envs={args.envs * actors}"]
            _, status = fleet(args.bin, work, "configs/simple_spread/ippo.toml", spread_sets,
                              [0], actors, args.envs, [])
            with open(os.path.join(status["run_dirs"][0], "summary.json")) as f:
                summary = json.load(f)
            rate = summary["env_steps_per_s"]
            measured[actors] = rate
            base = base or rate
            print(f"| {actors} | {rate:,.0f} | {rate / base:.2f}x | "
                  f"{status['accounting']['max_policy_lag']} |")
        print()
        model(args, measured)


def model(args, measured):
    """The capacity of one learner from its costs measured apart, beside the scaling runs."""
    env = dict(os.environ)

    def update_cost(actors):
        """`etmapg bench update` at the batch of `actors` actors."""
        return json.loads(last_line(
            [f"{args.bin}/etmapg", "bench", "update", "configs/simple_spread/ippo.toml",
             "--set", f"train.num_envs={args.envs * actors}",
             "--updates", str(max(10, 80 // actors))], env))

    updates = {n: update_cost(n) for n in sorted(measured)}
    ingest = json.loads(last_line([f"{args.bin}/etmapg", "bench", "ingest", "--rollouts", "200"],
                                  env))
    act = json.loads(last_line([f"{args.bin}/etmapg", "bench", "act", "--actors", "4",
                                "--seconds", "5"], env))
    decisions = updates[1]["decisions_per_env_step"]
    c_ingest = 1e6 / ingest["env_steps_per_s"]
    c_act = decisions * 1e6 / act["actions_per_s"]
    # One actor alternates with the update: its own time per env step is what the one-actor run
    # took beyond the update.
    c_actor = 1e6 / measured[1] - updates[1]["update_us_per_env_step"]
    r_actor = 1e6 / c_actor
    print(f"Capacity model (`configs/simple_spread/ippo.toml`, {args.envs} instances per actor, "
          f"batches of one rollout per actor): the learner's costs per env step, measured apart "
          f"on one thread each:")
    print()
    print("| cost | us per env step | from |")
    print("|---|---|---|")
    for n, u in updates.items():
        print(f"| update at {n} actor(s) ({u['batch_env_steps']:,}-step batches, with publishing) "
              f"| {u['update_us_per_env_step']:.1f} | `etmapg bench update "
              f"configs/simple_spread/ippo.toml --set train.num_envs={args.envs * n} --updates "
              f"{u['updates']}` |")
    print(f"| ingest (decode, validate, batch) | {c_ingest:.2f} | `etmapg bench ingest "
          f"--rollouts 200`: {ingest['env_steps_per_s']:,.0f} env steps/s |")
    print(f"| Act ({decisions:.0f} decisions per env step) | {c_act:.2f} | "
          f"`etmapg bench act --actors 4 --seconds 5`: {act['actions_per_s']:,.0f} actions/s, "
          f"p99 {act['round_trip_p99_us']:.0f} us |")
    print(f"| one actor of {args.envs} instances (its stepping and Act round trips) | "
          f"{c_actor:.1f} | the one-actor run above, less its update |")
    print()
    largest = max(updates)
    ceiling = {n: 1e6 / u["update_us_per_env_step"] for n, u in updates.items()}
    print(f"The model: the update runs on a thread of its own, the ingest and Act on others "
          f"({c_ingest + c_act:.1f} us per env step, a fraction of a core), so a learner with a "
          f"core to spare for them absorbs 1 / update env steps/s; one actor collects "
          f"{r_actor:,.0f} env steps/s when the learner keeps up; n actors train at "
          f"min(n x {r_actor:,.0f}, 1 / update) env steps/s (one actor alternates with the "
          f"update, so its rate is the measurement the actor's cost was taken from). Past "
          f"{largest} actors the update cost of {largest} is used.")
    print()
    cores = os.cpu_count()
    print(f"On this machine the learner and every actor share {cores} cores, which bounds the "
          f"rate by {cores} / (update + ingest + Act + actor) env steps/s, taking the actor's "
          f"whole time as work (it is partly waiting for its Act answers, so the bound is low).")
    print()
    print(f"| actors | learner ceiling (1 / update) | model env steps/s | {cores}-core bound | "
          "measured on this machine | measured / model |")
    print("|---|---|---|---|---|---|")
    for n in (1, 2, 4, 8, 16, 64, 256):
        top = ceiling[min(n, largest)]
        predicted = measured[1] if n == 1 else min(n * r_actor, top)
        got = measured.get(n)
        if got:
            work = updates[n]["update_us_per_env_step"] + c_ingest + c_act + c_actor
            row = f"| {n} | {top:,.0f} | {predicted:,.0f} | {cores * 1e6 / work:,.0f} | "
            row += f"{got:,.0f} | {got / predicted:.2f} |"
        else:
            row = f"| {n} | {top:,.0f} | {predicted:,.0f} | | (beyond this machine) | |"
        print(row)
    serves = ceiling[largest] / r_actor
    print()
    print(f"One learner serves about {serves:.1f} actors of {args.envs} instances before its "
          f"update is the bottleneck.")


if __name__ == "__main__":
    sys.exit(main())
