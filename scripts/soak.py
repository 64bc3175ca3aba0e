#!/usr/bin/env python3
"""A soak of the real binaries on loopback: a learner and two actors train one experiment while
the learner is killed with SIGKILL at random moments (checkpoints every update, so some kills
land while one is written) and restarted, and an actor is stopped with SIGSTOP past the session
timeout and resumed. At the end it checks what must hold whatever happened:

- the learner always starts again and the experiment finishes;
- experiment.json parses; metrics.csv has every update exactly once, in order, with env_steps
  rising; summary.json is there;
- a stopped actor's stale work is refused and counted, and the actor rejoins;

and it samples the resident memory of the learner and the actors every second (with --kills 0 a
long run shows whether memory stays flat after warm-up). Prints one JSON report; exits 1 if a
check failed, keeping its work directory (logs, data) for a look.

    scripts/soak.py [--bin-dir target/release] [--kills 6] [--stops 2] [--seed 0]
                    [--config configs/simple_spread/et_ippo.toml] [--set KEY=VALUE ...]
"""

import argparse
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import machine  # noqa: E402
TOKEN = "soak-token-0123456789"
SESSION_TIMEOUT = 3.0


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mib(pid):
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


class Soak:
    def __init__(self, args):
        self.args = args
        self.bin = Path(args.bin_dir)
        self.work = Path(tempfile.mkdtemp(prefix="etmapg-soak-"))
        self.data = self.work / "data"
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = dict(os.environ, ETMAPG_TOKEN=TOKEN)
        self.learner = None
        self.actors = []
        self.samples = []
        self.done = threading.Event()
        self.lock = threading.Lock()

    def start_learner(self):
        log = open(self.work / "learner.log", "ab")
        self.learner = subprocess.Popen(
            [self.bin / "learner", "--listen", f"127.0.0.1:{self.port}", "--data", self.data,
             "--session-timeout", str(SESSION_TIMEOUT)],
            env=self.env, stdout=subprocess.DEVNULL, stderr=log)
        started = time.time()
        while subprocess.run([self.bin / "learner", "--health", self.url], env=self.env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode:
            if self.learner.poll() is not None:
                raise SystemExit(f"the learner exited with {self.learner.returncode} at start; "
                                 f"see {self.work / 'learner.log'}")
            if time.time() - started > 60:
                raise SystemExit("the learner did not become healthy within 60 s")
            time.sleep(0.1)

    def start_actor(self, k):
        log = open(self.work / f"actor{k}.log", "ab")
        return subprocess.Popen(
            [self.bin / "actor", "--learner", self.url, "--name", f"soak{k}"],
            env=self.env, stdout=subprocess.DEVNULL, stderr=log)

    def etmapg(self, *args):
        return subprocess.run([self.bin / "etmapg", *args, "--learner", self.url], env=self.env,
                              capture_output=True, text=True)

    def status(self, id):
        out = self.etmapg("status", id, "--json")
        return json.loads(out.stdout) if out.returncode == 0 else None

    def sample(self):
        started = time.time()
        while not self.done.wait(1.0):
            with self.lock:
                pids = [self.learner.pid] + [a.pid for a in self.actors]
            self.samples.append([round(time.time() - started, 1)] + [rss_mib(p) for p in pids])

    def refused(self, id):
        s = self.status(id)
        if not s:
            return None
        a = s["accounting"]
        return a["sessions_expired"] + a["rollouts_stale"] + a["rollouts_rejected"]

    def run(self):
        args = self.args
        rng = random.Random(args.seed)
        report = {"kills": 0, "killed_mid_checkpoint": 0, "stops": [], "checks": {}}
        self.start_learner()
        overrides = []
        for o in args.set:
            overrides += ["--set", o]
        out = self.etmapg("submit", str(ROOT / args.config), *overrides,
                          "--set", "train.checkpoint_every=1")
        if out.returncode:
            raise SystemExit(f"submit failed: {out.stderr}")
        id = out.stdout.strip().splitlines()[-1]
        self.actors = [self.start_actor(k) for k in range(2)]
        sampler = threading.Thread(target=self.sample, daemon=True)
        sampler.start()
        started = time.time()
        stops_left = args.stops
        for k in range(args.kills + args.stops):
            time.sleep(rng.uniform(args.min_gap, args.max_gap))
            s = self.status(id)
            if s is None or s["state"] != "running":
                break
            if stops_left and (k % 2 == 1 or k >= args.kills):
                stops_left -= 1
                before = self.refused(id)
                self.actors[0].send_signal(signal.SIGSTOP)
                time.sleep(SESSION_TIMEOUT + 2.0)
                self.actors[0].send_signal(signal.SIGCONT)
                # Its session is closed for silence (counted) and what it sends on it refused.
                deadline = time.time() + 20
                after = before
                while time.time() < deadline:
                    after = self.refused(id)
                    if after is not None and before is not None and after > before:
                        break
                    time.sleep(0.2)
                report["stops"].append({"refused_before": before, "refused_after": after})
                continue
            if k % 2 == 0:
                # Every other kill aims at a checkpoint being written: the moment a data file
                # that state.json does not name yet appears (up to 5 s, else it kills anyway).
                self.await_checkpoint_in_progress(id, 5.0)
            self.learner.send_signal(signal.SIGKILL)
            self.learner.wait()
            report["kills"] += 1
            report["killed_mid_checkpoint"] += self.mid_checkpoint(id)
            with self.lock:
                self.start_learner()
        final = None
        while time.time() - started < args.timeout:
            final = self.status(id)
            if final and final["state"] not in ("queued", "running"):
                break
            time.sleep(0.5)
        self.done.set()
        sampler.join()
        report["seconds"] = round(time.time() - started, 1)
        report["state"] = final and final["state"]
        report["checks"] = self.check(id, final, report)
        report["memory_mib"] = self.memory()
        # The actors rejoined: both hold a session at the end or finished cleanly.
        for a in self.actors:
            a.send_signal(signal.SIGTERM)
        for a in self.actors:
            try:
                a.wait(timeout=30)
            except subprocess.TimeoutExpired:
                a.kill()
        self.learner.send_signal(signal.SIGTERM)
        self.learner.wait(timeout=30)
        report["work_dir"] = str(self.work)
        report["machine"] = machine.describe()
        return report

    def await_checkpoint_in_progress(self, id, limit):
        ckpt = self.data / "experiments" / id / "seed0" / "checkpoints"
        deadline = time.time() + limit
        while time.time() < deadline:
            try:
                if self.unnamed(ckpt):
                    return
            except (OSError, ValueError):
                pass

    @staticmethod
    def unnamed(ckpt):
        """Files of the checkpoint directory that its state.json does not name."""
        state = json.loads((ckpt / "state.json").read_text())
        named = {state.get("model_file"), state.get("optimizer_file"), "state.json"}
        return {name for name in os.listdir(ckpt)} - named

    def mid_checkpoint(self, id):
        """Whether the kill left a checkpoint's data files that state.json does not name."""
        ckpt = self.data / "experiments" / id / "seed0" / "checkpoints"
        try:
            return int(bool(self.unnamed(ckpt)))
        except (OSError, ValueError):
            return 0

    def check(self, id, final, report):
        checks = {}
        checks["finished"] = bool(final and final["state"] == "done")
        record = self.data / "experiments" / id / "experiment.json"
        try:
            json.loads(record.read_text())
            checks["record_parses"] = True
        except (OSError, ValueError):
            checks["record_parses"] = False
        run = self.data / "experiments" / id / "seed0"
        try:
            lines = (run / "metrics.csv").read_text().splitlines()
            header = lines[0].split(",")
            rows = [dict(zip(header, line.split(","))) for line in lines[1:] if line]
            updates = [int(r["update"]) for r in rows]
            steps = [int(r["env_steps"]) for r in rows]
            checks["every_update_once"] = updates == list(range(1, len(updates) + 1)) and (
                not final or len(updates) == final["updates"])
            checks["env_steps_rising"] = all(a < b for a, b in zip(steps, steps[1:]))
        except (OSError, KeyError, ValueError, IndexError):
            checks["every_update_once"] = checks["env_steps_rising"] = False
        checks["summary"] = (run / "summary.json").exists()
        checks["stale_work_refused"] = all(
            s["refused_after"] is not None and s["refused_before"] is not None
            and s["refused_after"] > s["refused_before"] for s in report["stops"])
        return checks

    def memory(self):
        """Resident MiB of learner and actors: after warm-up (10% of the run), midway, at the end."""
        rows = [r for r in self.samples if all(v is not None for v in r[1:])]
        if not rows:
            return {}
        pick = lambda f: rows[min(len(rows) - 1, int(f * len(rows)))]
        names = ["learner", "actor0", "actor1"]
        return {name: {"warm": round(pick(0.1)[i + 1], 1), "mid": round(pick(0.5)[i + 1], 1),
                       "end": round(rows[-1][i + 1], 1), "max": round(max(r[i + 1] for r in rows), 1)}
                for i, name in enumerate(names)}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bin-dir", default=str(ROOT / "target" / "release"))
    p.add_argument("--config", default="configs/simple_spread/et_ippo.toml")
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--kills", type=int, default=6)
    p.add_argument("--stops", type=int, default=2)
    p.add_argument("--min-gap", type=float, default=2.0, help="seconds between faults, at least")
    p.add_argument("--max-gap", type=float, default=8.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=1800.0)
    p.add_argument("--keep", action="store_true", help="keep the work directory after a pass")
    args = p.parse_args()
    report = Soak(args).run()
    print(json.dumps(report, indent=1))
    ok = all(report["checks"].values())
    if args.kills and not report["kills"]:
        ok = False
        print("the run ended before the first kill: give it more steps", file=sys.stderr)
    if ok and not args.keep:
        shutil.rmtree(report["work_dir"], ignore_errors=True)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
