"""End-to-end training speed of `etmapg train` against JaxMARL's IPPO, measured side by side.

Both train IPPO (time-triggered) on simple_spread (N = 3) with JaxMARL's MPE configuration
(16 envs x 128 steps, 4 epochs, 4 minibatches, 64 hidden units, tanh, lr 2.5e-4 annealed) for the
same number of environment steps, one after the other on the same machine; wall time includes
start-up and, for JaxMARL, compilation. etmapg runs twice, with `train.update_threads` 1 (one
thread computes the gradients) and 2 (each minibatch's gradient split over both cores). Prints a
Markdown table with the ratios for docs/BENCHMARKS.md; every number in it is one the commands
printed.

With --before BIN each etmapg row is also trained with the binary BIN (an earlier build), right
after the current one, and the table gains its rate and the ratio of the two.

Prerequisites:  cargo build --release -p etmapg;
                python3 -m venv /opt/jaxmarl-venv && /opt/jaxmarl-venv/bin/pip install jaxmarl
Run (from the repository root):  python3 scripts/bench_train.py --env-steps 10000000
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time

from machine import describe

JAX_PYTHON = "/opt/jaxmarl-venv/bin/python"


def last_json_line(cmd):
    print("$ " + " ".join(cmd), file=sys.stderr)
    start = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1]), time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-steps", type=int, default=10_000_000)
    parser.add_argument("--before", help="an earlier etmapg binary to measure beside this one")
    args = parser.parse_args()
    steps = str(args.env_steps)

    def train(binary, threads):
        with tempfile.TemporaryDirectory() as out:
            summary, wall = last_json_line([
                binary, "train", "configs/simple_spread/ippo.toml",
                "--set", f"train.total_env_steps={steps}", "--set", "train.eval_episodes=1",
                "--set", f"train.update_threads={threads}", "--out", f"{out}/run"])
        return summary, wall, summary["env_steps"] / wall

    ours = []
    for threads in (1, 2):
        now = train("target/release/etmapg", threads)
        before = train(args.before, threads) if args.before else None
        ours.append((threads, now, before))
    peer, peer_wall = last_json_line([JAX_PYTHON, "scripts/bench_jaxmarl_ippo.py", "--total-env-steps", steps])
    peer_rate = peer["env_steps"] / peer_wall
    print(describe())
    before_flag = " --before BEFORE" if args.before else ""
    print(f"Command: `python3 scripts/bench_train.py --env-steps {args.env_steps}{before_flag}`")
    print()
    header = "| implementation | env steps | wall s (whole process) | env steps/s | eval return | ratio to JaxMARL |"
    rule = "|---|---|---|---|---|---|"
    if args.before:
        header += " before: wall s | before: env steps/s | this / before |"
        rule += "---|---|---|"
    print(header)
    print(rule)
    for threads, (summary, wall, rate), before in ours:
        label = "1 thread" if threads == 1 else f"update_threads = {threads}"
        line = (f"| etmapg train (embedded, {label}) | {summary['env_steps']:,} | {wall:.1f} | {rate:,.0f} "
                f"| {summary['eval_return_mean']:.2f} (1 episode) | {rate / peer_rate:.2f}x |")
        if before:
            line += f" {before[1]:.1f} | {before[2]:,.0f} | {rate / before[2]:.2f}x |"
        print(line)
    peer_row = (f"| JaxMARL IPPO FF (jax {peer.get('jax_version')}, both cores) | {peer['env_steps']:,} "
                f"| {peer_wall:.1f} | {peer_rate:,.0f} | | 1.00x |")
    print(peer_row + (" | | |" if args.before else ""))


if __name__ == "__main__":
    main()
