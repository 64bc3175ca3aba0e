"""Environment stepping speed of etmapg against the reference mpe2, measured side by side.

Runs `etmapg bench env` (release build) and `scripts/bench_mpe2.py` one after the other on the
same machine with the same environments and prints a Markdown table with the ratio, for
docs/BENCHMARKS.md. Every number in the table is one that those two commands printed.

Prerequisites:  cargo build --release -p etmapg;  pip install mpe2==1.1.1
Run (from the repository root):  python3 scripts/bench_envs.py --seconds 10
With --before BIN every etmapg row is also run with the binary BIN (an earlier build), right after
the current one, and the table gains its rate and the ratio of the two.
"""

import argparse
import json
import subprocess
import sys

from machine import describe

ETMAPG = "target/release/etmapg"


def last_json_line(cmd):
    print("$ " + " ".join(cmd), file=sys.stderr)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--envs", type=int, default=64, help="etmapg instances per run")
    parser.add_argument("--before", help="an earlier etmapg binary to measure beside this one")
    args = parser.parse_args()
    seconds = str(args.seconds)

    def bench(binary, env, threads):
        return last_json_line([binary, "bench", "env", "--env", env, "--envs", str(args.envs),
                               "--threads", str(threads), "--seconds", seconds])

    def measure(env, threads, peer):
        ours = bench(ETMAPG, env, threads)
        before = bench(args.before, env, threads) if args.before else None
        rows.append((env, ours, threads, peer, before))

    rows = []
    for env in ["simple_spread", "simple_reference"]:
        peer = last_json_line([sys.executable, "scripts/bench_mpe2.py", "--env", env, "--seconds", seconds])
        for threads in [1, 2]:
            measure(env, threads, peer)
    for env in ["single_integrator", "matrix_game"]:
        measure(env, 1, None)

    print(describe())
    before_flag = " --before BEFORE" if args.before else ""
    print(f"Command: `python3 scripts/bench_envs.py --seconds {args.seconds} --envs {args.envs}"
          f"{before_flag}`")
    print()
    header = ("| environment | agents | etmapg threads | etmapg env steps/s | etmapg agent steps/s "
              "| mpe2 env steps/s (1 thread) | ratio |")
    rule = "|---|---|---|---|---|---|---|"
    if args.before:
        header += " before: env steps/s | this / before |"
        rule += "---|---|"
    print(header)
    print(rule)
    for env, ours, threads, peer, before in rows:
        peer_rate = f"{peer['env_steps_per_s']:,.0f}" if peer else "-"
        ratio = f"{ours['env_steps_per_s'] / peer['env_steps_per_s']:,.0f}x" if peer else "-"
        line = (f"| {env} | {ours['n_agents']} | {threads} | {ours['env_steps_per_s']:,.0f} "
                f"| {ours['agent_steps_per_s']:,.0f} | {peer_rate} | {ratio} |")
        if before:
            line += (f" {before['env_steps_per_s']:,.0f} "
                     f"| {ours['env_steps_per_s'] / before['env_steps_per_s']:.2f}x |")
        print(line)


if __name__ == "__main__":
    main()
