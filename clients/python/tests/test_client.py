"""The client against a real learner and actor (the binaries of `cargo build --bins`, from
`ETMAPG_BIN_DIR`, default `target/debug` of this checkout), on a free port of 127.0.0.1.

    python -m unittest discover clients/python/tests
"""

import csv
import math
import os
import re
import subprocess
import tempfile
import time
import unittest

from etmapg_client import Client, EtmapgError

ROOT = os.path.normpath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
BIN = os.environ.get("ETMAPG_BIN_DIR", os.path.join(ROOT, "target", "debug"))
TOKEN = "a-test-token-long-enough-to-be-a-secret"

# The matrix game in batches of 4 instances x 16 steps = 64 env steps: 640 steps are 10 updates.
CONFIG = """
[env]
name = "matrix_game"

[trigger]
mode = "learned"

[train]
total_env_steps = 640
num_envs = 4
rollout_len = 16
eval_episodes = 5
"""
BATCH, UPDATES = 4 * 16, 10


class AgainstALearner(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        for name in ("learner", "actor"):
            if not os.path.exists(os.path.join(BIN, name)):
                raise unittest.SkipTest(f"no {name} binary in {BIN}: run cargo build --bins")
        cls.tmp = tempfile.TemporaryDirectory()
        cls.log = open(os.path.join(cls.tmp.name, "learner.log"), "w+")
        env = dict(os.environ, ETMAPG_TOKEN=TOKEN, RUST_LOG="warn")
        cls.learner = subprocess.Popen(
            [os.path.join(BIN, "learner"), "--listen", "127.0.0.1:0",
             "--data", os.path.join(cls.tmp.name, "data")],
            stderr=cls.log, stdout=subprocess.DEVNULL, env=env)
        cls.address = cls._bound_address()
        cls.actor = subprocess.Popen(
            [os.path.join(BIN, "actor"), "--learner", f"http://{cls.address}"],
            stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL, env=env)
        cls.client = Client(cls.address, token=TOKEN)

    @classmethod
    def _bound_address(cls):
        deadline = time.time() + 60
        while time.time() < deadline:
            cls.log.seek(0)
            found = re.search(r"^learner: listening on (\S+)$", cls.log.read(), re.M)
            if found:
                return found.group(1)
            if cls.learner.poll() is not None:
                raise RuntimeError("the learner exited before listening")
            time.sleep(0.05)
        raise RuntimeError("the learner did not say where it listens")

    @classmethod
    def tearDownClass(cls):
        cls.client.close()
        for process in (cls.actor, cls.learner):
            process.terminate()
            process.wait(timeout=30)
        cls.log.close()
        cls.tmp.cleanup()

    def test_a_submitted_experiment_is_followed_to_its_end_row_by_row(self):
        experiment_id = self.client.submit(CONFIG, seeds=[3])
        self.assertRegex(experiment_id, r"^exp-\d{4}$")
        events = list(self.client.watch(experiment_id))
        rows = [e["metrics"] for e in events if "metrics" in e]
        states = [e["experiment"]["state"] for e in events if "experiment" in e]
        # One row per update, every update a whole batch further.
        self.assertEqual([r["update"] for r in rows], list(range(1, UPDATES + 1)))
        self.assertEqual([r["env_steps"] for r in rows],
                         [BATCH * k for k in range(1, UPDATES + 1)])
        self.assertEqual(states[-1], "done")
        final = self.client.status(experiment_id)
        self.assertEqual(final["state"], "done")
        self.assertEqual(final["seeds"], [3])
        self.assertEqual((final["env_steps"], final["updates"]), (BATCH * UPDATES, UPDATES))
        # The streamed rows are the run's metrics.csv, read here on their own.
        with open(os.path.join(final["run_dirs"][0], "metrics.csv")) as f:
            written = list(csv.DictReader(f))
        self.assertEqual(len(written), len(rows))
        for row, line in zip(rows, written):
            self.assertEqual(set(line), set(row) - {"run"})
            for column in ("update", "env_steps", "policy_calls", "act_requests"):
                self.assertEqual(row[column], int(line[column]), column)
            # An update in which no episode ended has no return: an empty field, NaN here.
            written_return = float(line["episode_return"] or "nan")
            if math.isnan(written_return):
                self.assertTrue(math.isnan(row["episode_return"]))
            else:
                self.assertAlmostEqual(row["episode_return"], written_return)
        # The summary is the run's summary.json, parsed.
        summary = final["summaries"][0]
        self.assertEqual(final["runs"], [], "nothing in progress once done")
        self.assertEqual(summary["eval_episodes"], 5)
        self.assertEqual(summary["env_steps"], BATCH * UPDATES)
        # Every agent-step of the run was counted once.
        self.assertEqual(final["accounting"]["agent_steps"], 2 * BATCH * UPDATES)
        self.assertIn(experiment_id, [e["id"] for e in self.client.list(page_size=1)])

    def test_a_bad_config_is_refused_naming_its_field(self):
        with self.assertRaises(EtmapgError) as refused:
            self.client.submit(CONFIG.replace("num_envs = 4", "num_envs = 4\nlr = -1"))
        self.assertEqual(refused.exception.code, "INVALID_ARGUMENT")
        self.assertEqual(refused.exception.field, "train.lr")

    def test_an_unknown_experiment_is_not_found_and_an_ended_one_cannot_be_cancelled(self):
        with self.assertRaises(EtmapgError) as missing:
            self.client.status("exp-9999")
        self.assertEqual(missing.exception.code, "NOT_FOUND")
        experiment_id = self.client.submit(CONFIG.replace("640", "64000"))
        cancelled = self.client.cancel(experiment_id)
        self.assertEqual(cancelled["state"], "cancelled")
        self.assertEqual(self.client.wait(experiment_id)["state"], "cancelled")
        with self.assertRaises(EtmapgError) as again:
            self.client.cancel(experiment_id)
        self.assertEqual(again.exception.code, "FAILED_PRECONDITION")

    def test_a_call_without_the_token_is_unauthenticated(self):
        with Client(self.address) as anonymous:
            with self.assertRaises(EtmapgError) as refused:
                anonymous.list()
        self.assertEqual(refused.exception.code, "UNAUTHENTICATED")


if __name__ == "__main__":
    unittest.main()
