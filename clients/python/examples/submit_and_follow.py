"""Submits a config to a learner, prints each update as it is logged, and the final evaluation.

    python clients/python/examples/submit_and_follow.py configs/matrix_game/et_ippo.toml \
        --learner 127.0.0.1:50051 --seeds 0 1
"""

import argparse
import os
import sys

from etmapg_client import Client, EtmapgError


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", help="an experiment config (TOML)")
    parser.add_argument("--learner", default="127.0.0.1:50051")
    parser.add_argument("--seeds", type=int, nargs="*", default=[])
    parser.add_argument("--token", default=os.environ.get("ETMAPG_TOKEN"))
    args = parser.parse_args()
    with open(args.config) as f:
        config = f.read()
    with Client(args.learner, token=args.token) as learner:
        try:
            experiment_id = learner.submit(config, seeds=args.seeds)
            print(f"submitted {experiment_id}")
            for event in learner.watch(experiment_id):
                if "experiment" in event:
                    e = event["experiment"]
                    print(f"{e['id']}: {e['state']} (run {e['run'] + 1} of {len(e['seeds'])})")
                else:
                    row = event["metrics"]
                    print(f"  run {row['run']} update {row['update']:>5} "
                          f"env steps {row['env_steps']:>9} return {row['episode_return']:9.3f} "
                          f"trigger rate {row['trigger_rate']:.3f}")
            final = learner.status(experiment_id)
        except EtmapgError as err:
            sys.exit(f"error: {err}")
    for seed, summary in zip(final["seeds"], final["summaries"]):
        if summary is None:
            print(f"seed {seed}: did not finish")
            continue
        print(f"seed {seed}: evaluation return {summary['eval_return_mean']:.3f} "
              f"+- {summary['eval_return_se']:.3f}, trigger rate {summary['eval_trigger_rate']:.3f}")
    if final["state"] != "done":
        sys.exit(f"{experiment_id} ended {final['state']}: {final['error']}")


if __name__ == "__main__":
    main()
