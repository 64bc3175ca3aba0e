"""Benchmarks of the distributed mode, printed as markdown for docs/BENCHMARKS.md.

1. Act round trips on loopback gRPC with 1, 4 and 16 concurrent actors (`etmapg bench act`).
2. The learner's trajectory ingest (`etmapg bench ingest`).
3. The same simple_spread config trained embedded (`etmapg train`) and distributed (a `learner`
   process and one `actor` process on loopback): env steps/s side by side, synchronous and
   collecting ahead (`train.collect_ahead = 1`).
4. Distributed simple_spread, `always` against `learned`: policy-server calls and Act bytes per
   env step, from the learner's accounting.

Usage: python3 scripts/bench_distributed.py [--env-steps N] [--bin target/release]
"""

import argparse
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


def run(cmd, **kw):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, **kw)
    return out.stdout.strip().splitlines()[-1]


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def distributed(bin_dir, config, overrides, work):
    """Trains `config` on a learner process with one actor process; returns the status JSON and
    the run's summary.json."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = dict(os.environ, ETMAPG_TOKEN=secrets.token_hex(8))
    data = os.path.join(work, f"data-{port}")
    learner = subprocess.Popen(
        [f"{bin_dir}/learner", "--listen", f"127.0.0.1:{port}", "--data", data],
        env=env, stderr=subprocess.DEVNULL)
    actor = None
    try:
        for _ in range(100):
            if subprocess.run([f"{bin_dir}/learner", "--health", url], env=env,
                              capture_output=True).returncode == 0:
                break
            time.sleep(0.1)
        actor = subprocess.Popen([f"{bin_dir}/actor", "--learner", url], env=env,
                                 stderr=subprocess.DEVNULL)
        sets = sum((["--set", o] for o in overrides), [])
        exp = run([f"{bin_dir}/etmapg", "submit", config, "--learner", url, *sets], env=env)
        subprocess.run([f"{bin_dir}/etmapg", "watch", exp, "--learner", url], env=env,
                       check=True, capture_output=True)
        status = json.loads(run([f"{bin_dir}/etmapg", "status", exp, "--json", "--learner", url],
                                env=env))
        with open(os.path.join(status["run_dirs"][0], "summary.json")) as f:
            return status, json.load(f)
    finally:
        for p in (actor, learner):
            if p is not None:
                p.send_signal(signal.SIGTERM)
                p.wait(timeout=60)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--env-steps", type=int, default=500_000)
    parser.add_argument("--bin", default="target/release")
    parser.add_argument("--act-seconds", type=float, default=5.0)
    args = parser.parse_args()
    b = args.bin
    print(describe())
    print()
    print(f"Command: `python3 scripts/bench_distributed.py --env-steps {args.env_steps}`")
    print()
    print("| actors | requests | agents per request | Act round trip p50 (us) | p99 (us) | actions/s |")
    print("|---|---|---|---|---|---|")
    for actors in (1, 4, 16):
        r = json.loads(run([f"{b}/etmapg", "bench", "act", "--actors", str(actors),
                            "--seconds", str(args.act_seconds)]))
        print(f"| {actors} | {r['requests']:,} | {r['agents_per_request']} | "
              f"{r['round_trip_p50_us']:.0f} | {r['round_trip_p99_us']:.0f} | {r['actions_per_s']:,.0f} |")
    print()
    r = json.loads(run([f"{b}/etmapg", "bench", "ingest", "--rollouts", "200"]))
    print(f"Ingest: {r['rollouts']} rollouts of {r['env_steps_per_rollout']:,} env steps "
          f"({r['bytes_per_rollout']:,} bytes each) in {r['seconds']:.2f} s: "
          f"{r['rollouts_per_s']:.0f} rollouts/s, {r['env_steps_per_s']:,.0f} env steps/s, "
          f"{r['megabytes_per_s']:.0f} MB/s.")
    print()
    overrides = [f"train.total_env_steps={args.env_steps}", "train.eval_episodes=20"]
    with tempfile.TemporaryDirectory() as work:
        rows = []
        ahead_rows = []
        for mode_config in ("configs/simple_spread/ippo.toml", "configs/simple_spread/et_ippo.toml"):
            by_ahead = {}
            for ahead in (0, 1):
                sets = overrides + [f"train.collect_ahead={ahead}"]
                out = os.path.join(work, f"{os.path.basename(mode_config)}-embedded-{ahead}")
                embedded = json.loads(run([f"{b}/etmapg", "train", mode_config, "--out", out,
                                           *sum((["--set", o] for o in sets), [])]))
                status, summary = distributed(b, mode_config, sets, work)
                by_ahead[ahead] = (embedded, summary)
                if ahead == 0:
                    rows.append((mode_config, embedded, status, summary))
            ahead_rows.append((mode_config, by_ahead))
        print("| config | embedded env steps/s | distributed (1 actor) env steps/s | ratio |")
        print("|---|---|---|---|")
        for config, embedded, _, summary in rows:
            ratio = summary["env_steps_per_s"] / embedded["env_steps_per_s"]
            print(f"| `{config}` | {embedded['env_steps_per_s']:,.0f} | "
                  f"{summary['env_steps_per_s']:,.0f} | {ratio:.2f}x |")
        print()
        print("Collecting ahead (`train.collect_ahead = 1`: the actor steps its next rollout "
              "while the update runs), against the synchronous default (0):")
        print()
        print("| config | collect_ahead | embedded env steps/s | distributed (1 actor) env steps/s | "
              "distributed / embedded at 0 | eval return embedded | distributed |")
        print("|---|---|---|---|---|---|---|")
        for config, by_ahead in ahead_rows:
            base = by_ahead[0][0]["env_steps_per_s"]
            for ahead, (embedded, summary) in by_ahead.items():
                print(f"| `{config}` | {ahead} | {embedded['env_steps_per_s']:,.0f} | "
                      f"{summary['env_steps_per_s']:,.0f} | {summary['env_steps_per_s'] / base:.2f}x | "
                      f"{embedded['eval_return_mean']:.3f} | {summary['eval_return_mean']:.3f} |")
        print()
        print("| config (distributed) | env steps | trigger rate | policy calls per env step | "
              "Act bytes up per env step | down per env step | eval return |")
        print("|---|---|---|---|---|---|---|")
        calls = []
        for config, _, status, summary in rows:
            a = status["accounting"]
            steps = status["env_steps"]
            calls.append(a["policy_calls"] / steps)
            print(f"| `{config}` | {steps:,} | {a['policy_calls'] / a['agent_steps']:.3f} | "
                  f"{a['policy_calls'] / steps:.3f} | {a['bytes_up'] / steps:.1f} | "
                  f"{a['bytes_down'] / steps:.1f} | {summary['eval_return_mean']:.3f} |")
        print()
        print(f"Learned triggers make {100 * (1 - calls[1] / calls[0]):.1f}% fewer policy-server "
              f"calls than always at this budget.")


if __name__ == "__main__":
    sys.exit(main())
