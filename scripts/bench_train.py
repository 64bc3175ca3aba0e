"""End-to-end training speed of `etmapg train` against JaxMARL's IPPO, measured side by side.

Both train IPPO (time-triggered) on simple_spread (N = 3) with JaxMARL's MPE configuration
(16 envs x 128 steps, 4 epochs, 4 minibatches, 64 hidden units, tanh, lr 2.5e-4 annealed) for the
same number of environment steps, one after the other on the same machine; wall time includes
start-up and, for JaxMARL, compilation. Prints a Markdown table with the ratio for
docs/BENCHMARKS.md; every number in it is one the two commands printed.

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
    args = parser.parse_args()
    steps = str(args.env_steps)
    with tempfile.TemporaryDirectory() as out:
        ours, ours_wall = last_json_line(["target/release/etmapg", "train", "configs/simple_spread/ippo.toml",
                                          "--set", f"train.total_env_steps={steps}", "--set", "train.eval_episodes=1",
                                          "--out", f"{out}/run"])
    peer, peer_wall = last_json_line([JAX_PYTHON, "scripts/bench_jaxmarl_ippo.py", "--total-env-steps", steps])
    ours_rate = ours["env_steps"] / ours_wall
    peer_rate = peer["env_steps"] / peer_wall
    print(describe())
    print(f"Command: `python3 scripts/bench_train.py --env-steps {args.env_steps}`")
    print()
    print("| implementation | env steps | wall s (whole process) | env steps/s | ratio to JaxMARL |")
    print("|---|---|---|---|---|")
    print(f"| etmapg train (embedded, 1 thread) | {ours['env_steps']:,} | {ours_wall:.1f} | {ours_rate:,.0f} | {ours_rate / peer_rate:.2f}x |")
    print(f"| JaxMARL IPPO FF (jax {peer.get('jax_version')}, both cores) | {peer['env_steps']:,} | {peer_wall:.1f} | {peer_rate:,.0f} | 1.00x |")


if __name__ == "__main__":
    main()
