"""Whether committed records reproduce here: each record's config trained for its first update.

    python3 scripts/check_records.py [--bin PATH] [RECORD_DIR...]

For every record (a directory under results/ with config.toml, metrics.csv and summary.json;
default: all of them but results/history/), trains the record's resolved config for exactly the
env steps of its first logged update into a temporary directory and compares that update's
metrics row with the record's, column by column (all but the wall-clock ones). A record whose
first update differs does not reproduce with this build on this machine; one whose first update
agrees has, in every column, the same losses, entropies, KL and gradient norms, which a
difference anywhere in the update's arithmetic would change. Prints one line per record:
`SAME path` or `DIFF path columns...`, and exits 1 if any differs.
"""

import argparse
import csv
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Columns that measure time, not the run.
CLOCK = {"env_steps_per_s", "wall_s"}


def first_row(metrics: Path) -> dict:
    with metrics.open() as f:
        row = next(csv.DictReader(f))
    if row["update"] != "1":
        raise SystemExit(f"{metrics}: the first row is update {row['update']}, not 1")
    return row


def check(binary: Path, record: Path, scratch: Path) -> list:
    """The columns of update 1 that differ between the record and a fresh training."""
    want = first_row(record / "metrics.csv")
    out = scratch / record.relative_to(ROOT).as_posix().replace("/", "_")
    run = subprocess.run(
        [str(binary), "train", str(record / "config.toml"),
         "--set", f"train.total_env_steps={want['env_steps']}", "--out", str(out)],
        capture_output=True, text=True)
    if run.returncode != 0:
        raise SystemExit(f"{record}: training failed:\n{run.stderr[-2000:]}")
    got = first_row(out / "metrics.csv")
    return [c for c in want if c not in CLOCK and want[c] != got.get(c)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("records", nargs="*", type=Path)
    parser.add_argument("--bin", type=Path, default=ROOT / "target/release/etmapg")
    args = parser.parse_args()
    records = [r.resolve() for r in args.records] or sorted(
        p.parent for p in (ROOT / "results").glob("**/summary.json")
        if "history" not in p.relative_to(ROOT / "results").parts)
    if not args.bin.exists():
        raise SystemExit(f"no binary at {args.bin}: cargo build --release -p etmapg")
    differing = 0
    with tempfile.TemporaryDirectory() as scratch:
        for record in records:
            columns = check(args.bin, record, Path(scratch))
            name = record.relative_to(ROOT)
            print(f"DIFF {name} {' '.join(columns)}" if columns else f"SAME {name}", flush=True)
            differing += bool(columns)
    return 1 if differing else 0


if __name__ == "__main__":
    sys.exit(main())
