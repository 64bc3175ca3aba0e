"""The cost of AET training as the team grows: `etmapg bench flops` of configs/ENV/aet_ippo.toml
at N = 3, 6, 10 and 20 agents: on `simple_spread` (the default) on the complete graph, a
radius-0.5 graph and the graph of each agent's 2 nearest; on `single_integrator`, whose
observation does not grow with N, on the complete graph and the chain (neighbours i - 1, i + 1).
Printed as a markdown table for docs/BENCHMARKS.md. With `--before DIR`, every point is trained
by that directory's `etmapg` too, right after, and the table sets the two rates side by side.

Usage: python3 scripts/bench_team_size.py [--env simple_spread|single_integrator]
    [--env-steps N] [--bin target/release] [--before DIR]
"""

import argparse
import json
import subprocess
import sys

from machine import describe

GRAPHS = {
    "simple_spread": {
        "full": [],
        "radius 0.5": ["--set", 'trigger.comm_graph="radius"', "--set",
                       "trigger.comm_radius=0.5"],
        "nearest 2": ["--set", 'trigger.comm_graph="nearest"', "--set", "trigger.comm_k=2"],
    },
    "single_integrator": {
        "full": [],
        "chain": ["--set", 'trigger.comm_graph="chain"'],
    },
}


def flops(bin_dir, env, n, sets, env_steps):
    out = subprocess.run(
        [f"{bin_dir}/etmapg", "bench", "flops", f"configs/{env}/aet_ippo.toml",
         "--set", f"env.n_agents={n}", "--set", "train.eval_episodes=1", *sets,
         "--env-steps", str(env_steps)],
        check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", choices=sorted(GRAPHS), default="simple_spread")
    parser.add_argument("--env-steps", type=int, default=102_400)
    parser.add_argument("--bin", default="target/release")
    parser.add_argument("--before", help="a directory with an earlier build's etmapg")
    args = parser.parse_args()
    print(describe())
    print()
    before = f" --before {args.before}" if args.before else ""
    env = "" if args.env == "simple_spread" else f" --env {args.env}"
    print(f"Command: `python3 scripts/bench_team_size.py{env} --env-steps {args.env_steps}{before}`")
    print()
    header = ("| agents | graph | trigger rate | FLOPs / env step | FLOPs / agent-step | "
              "env steps/s | agent steps/s | us / agent-step |")
    rule = "|---|---|---|---|---|---|---|---|"
    if args.before:
        header += " before: env steps/s | this / before |"
        rule += "---|---|"
    print(header)
    print(rule)
    for n in (3, 6, 10, 20):
        for graph, sets in GRAPHS[args.env].items():
            r = flops(args.bin, args.env, n, sets, args.env_steps)
            row = (f"| {n} | {graph} | {r['trigger_rate']:.3f} | {r['flops_per_env_step']:,.0f} | "
                   f"{r['flops_per_env_step'] / n:,.0f} | {r['env_steps_per_s']:,.0f} | "
                   f"{r['env_steps_per_s'] * n:,.0f} | "
                   f"{1e6 / (r['env_steps_per_s'] * n):.1f} |")
            if args.before:
                b = flops(args.before, args.env, n, sets, args.env_steps)
                row += (f" {b['env_steps_per_s']:,.0f} | "
                        f"{r['env_steps_per_s'] / b['env_steps_per_s']:.2f}x |")
            print(row, flush=True)


if __name__ == "__main__":
    sys.exit(main())
