"""The update's cost per env step with the build before the allocator settings
(etmapg_common::process::keep_freed_memory) and with this one, side by side.

Runs `etmapg bench update configs/simple_spread/ippo.toml --set train.num_envs=N --updates 640/N`
for N = 16 and 64 (2,048- and 8,192-step batches), alternating the two binaries round by round,
and prints a markdown table of every round's update us per env step, the means and their ratio.

Run (from the repository root, after `cargo build --release -p etmapg`):
    python3 scripts/bench_allocator.py --before PATH_TO_THE_OLDER_ETMAPG [--rounds 3]
"""

import argparse
import json
import statistics
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = "configs/simple_spread/ippo.toml"


def update_us(binary, num_envs):
    out = subprocess.run(
        [binary, "bench", "update", CONFIG, "--set", f"train.num_envs={num_envs}",
         "--updates", str(640 // num_envs)],
        cwd=ROOT, check=True, capture_output=True, text=True).stdout
    return json.loads(out)["update_us_per_env_step"]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--before", required=True)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    after = str(ROOT / "target" / "release" / "etmapg")
    sizes = (16, 64)
    times = {(b, n): [] for b in ("before", "after") for n in sizes}
    for _ in range(args.rounds):
        for label, binary in (("before", args.before), ("after", after)):
            for n in sizes:
                times[(label, n)].append(update_us(binary, n))
    print("| batch | before: update us / env step | after | after / before (means) |")
    print("|---|---|---|---|")
    for n in sizes:
        b, a = times[("before", n)], times[("after", n)]
        show = lambda v: ", ".join(f"{x:.1f}" for x in v) + f" (mean {statistics.mean(v):.1f})"
        print(f"| {n * 128:,} steps ({n} x 128) | {show(b)} | {show(a)} | "
              f"{statistics.mean(a) / statistics.mean(b):.2f} |")


if __name__ == "__main__":
    main()
