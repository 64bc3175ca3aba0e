"""Measure the throughput of the Python reference implementation `mpe2` 1.1.1.

Steps a `simple_spread_v3` or `simple_reference_v3` parallel env (max_cycles=25,
discrete actions) with uniformly random actions for a fixed wall-clock time,
resetting whenever the agents are truncated.  One env step is one parallel
`step` call.  Progress goes to stderr; the last stdout line is a JSON object:
{"impl", "mpe2_version", "env", "n_agents", "env_steps", "seconds",
 "env_steps_per_s", "agent_steps_per_s"}.

Prerequisite:  pip install mpe2==1.1.1
Run:  python3 scripts/bench_mpe2.py --env simple_spread --n-agents 3 --seconds 10 --seed 0
"""

import argparse
import json
import sys
import time

import numpy as np
from mpe2 import simple_reference_v3, simple_spread_v3

MPE2_VERSION = "1.1.1"
PROGRESS_INTERVAL_S = 1.0


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=["simple_spread", "simple_reference"], default="simple_spread")
    parser.add_argument("--n-agents", type=int, default=None, help="number of agents (simple_spread only, default 3)")
    parser.add_argument("--seconds", type=float, default=10.0, help="wall-clock duration of the run")
    parser.add_argument("--seed", type=int, default=0, help="seed for the env reset and the action sampler")
    args = parser.parse_args()
    if args.env == "simple_reference" and args.n_agents is not None:
        parser.error("--n-agents only applies to simple_spread")
    if args.env == "simple_spread" and args.n_agents is None:
        args.n_agents = 3
    return args


def make_env(args):
    if args.env == "simple_spread":
        return simple_spread_v3.parallel_env(N=args.n_agents, max_cycles=25, continuous_actions=False)
    return simple_reference_v3.parallel_env(max_cycles=25, continuous_actions=False)


def main():
    args = parse_args()
    rng = np.random.default_rng(args.seed)
    penv = make_env(args)
    penv.reset(seed=args.seed)
    names = penv.possible_agents
    n_actions = [penv.action_space(n).n for n in names]

    env_steps = 0
    start = time.perf_counter()
    next_report = start + PROGRESS_INTERVAL_S
    now = start
    while now - start < args.seconds:
        actions = {n: int(rng.integers(k)) for n, k in zip(names, n_actions)}
        _obs, _rew, _term, trunc, _info = penv.step(actions)
        env_steps += 1
        if any(trunc.values()):
            penv.reset()
        now = time.perf_counter()
        if now >= next_report:
            print(f"{now - start:6.1f}s  {env_steps} env steps", file=sys.stderr)
            next_report += PROGRESS_INTERVAL_S
    elapsed = now - start
    penv.close()

    env_steps_per_s = env_steps / elapsed
    result = {
        "impl": "mpe2",
        "mpe2_version": MPE2_VERSION,
        "env": args.env,
        "n_agents": len(names),
        "env_steps": env_steps,
        "seconds": elapsed,
        "env_steps_per_s": env_steps_per_s,
        "agent_steps_per_s": env_steps_per_s * len(names),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
