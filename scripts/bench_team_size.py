"""The cost of AET training as the team grows: `etmapg bench flops` of configs/simple_spread/
aet_ippo.toml at N = 3, 6, 10 and 20 agents, on the complete graph and on a radius-0.5 graph,
printed as a markdown table for docs/BENCHMARKS.md.

Usage: python3 scripts/bench_team_size.py [--env-steps N] [--bin target/release]
"""

import argparse
import json
import subprocess
import sys

from machine import describe

GRAPHS = {
    "full": [],
    "radius 0.5": ["--set", 'trigger.comm_graph="radius"', "--set", "trigger.comm_radius=0.5"],
}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--env-steps", type=int, default=102_400)
    parser.add_argument("--bin", default="target/release")
    args = parser.parse_args()
    print(describe())
    print()
    print(f"Command: `python3 scripts/bench_team_size.py --env-steps {args.env_steps}`")
    print()
    print("| agents | graph | trigger rate | FLOPs / env step | FLOPs / agent-step | env steps/s | agent steps/s |")
    print("|---|---|---|---|---|---|---|")
    for n in (3, 6, 10, 20):
        for graph, sets in GRAPHS.items():
            out = subprocess.run(
                [f"{args.bin}/etmapg", "bench", "flops", "configs/simple_spread/aet_ippo.toml",
                 "--set", f"env.n_agents={n}", "--set", "train.eval_episodes=1", *sets,
                 "--env-steps", str(args.env_steps)],
                check=True, capture_output=True, text=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"| {n} | {graph} | {r['trigger_rate']:.3f} | {r['flops_per_env_step']:,.0f} | "
                  f"{r['flops_per_env_step'] / n:,.0f} | {r['env_steps_per_s']:,.0f} | "
                  f"{r['env_steps_per_s'] * n:,.0f} |", flush=True)


if __name__ == "__main__":
    sys.exit(main())
