"""Tests of the helpers scripts/results_report.py words its prose with, against hand-worked cases.

Run (from the repository root):  python3 -m unittest discover -s scripts -p 'test_*.py'
"""

import re
import sys
import unittest
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_report as report  # noqa: E402


class Wording(unittest.TestCase):
    def test_below_is_the_gap_in_percent_of_the_second(self):
        # -11 against -10: 1 below, 10% of |-10|; 11 against 10 is 10% above, so -10.0.
        self.assertEqual(report.below(-11.0, -10.0), "10.0")
        self.assertEqual(report.below(9.0, 10.0), "10.0")
        self.assertEqual(report.below(11.0, 10.0), "-10.0")

    def test_level_within_two_standard_errors_of_the_difference(self):
        point = lambda ret, se: SimpleNamespace(ret=ret, se=se)
        # Standard errors 0.1 and 0.1: the difference's is 0.141, two of them 0.283.
        self.assertEqual(report.level(point(1.0, 0.1), point(1.25, 0.1), "IPPO"), "level with IPPO")
        self.assertEqual(report.level(point(1.0, 0.1), point(1.3, 0.1), "IPPO"), "below IPPO")
        self.assertEqual(report.level(point(1.3, 0.1), point(1.0, 0.1), "IPPO"), "above IPPO")

    def test_fill_never_breaks_inside_an_equation(self):
        # Wherever the breaks fall, no line may begin "3." (a Markdown list) or "= 3".
        for lead in range(40):
            text = "x" * lead + " at N = 3. At N = 10 the team, and N = 20. " * 6
            lines = report.fill(text, width=50).splitlines()
            self.assertEqual(" ".join(lines), " ".join(text.split()))
            for line in lines:
                self.assertIsNone(re.match(r"\d+\.|= ", line), line)

    def test_bullets_hang_under_their_dash(self):
        lines = report.bullet("word " * 60).splitlines()
        self.assertTrue(lines[0].startswith("- "))
        self.assertTrue(all(line.startswith("  ") and len(line) <= 98 for line in lines[1:]))

    def test_a_run_is_scored_at_another_penalty_by_its_chosen_events(self):
        # Trained at 0.04, return -10, penalised -10.2: 0.2 / 0.04 = 5 chosen events per
        # agent-episode, so at 0.08 it scores -10 - 5 x 0.08 = -10.4; at its own penalty its
        # penalised return.
        run = SimpleNamespace(configs=[{"trigger": {"penalty": 0.04}}],
                              summaries=[{"eval_return_mean": -10.0, "eval_penalised_return_mean": -10.2}])
        self.assertAlmostEqual(report.scored(run, 0.08)[0], -10.4)
        self.assertAlmostEqual(report.scored(run, 0.04)[0], -10.2)

    def test_a_paired_change_is_the_mean_of_the_seeds_differences(self):
        # Seeds at -18 and -17 as trained, -17.8 and -16.6 evaluated again: +0.2 and +0.4, mean 0.3,
        # standard error 0.1 (sd 0.1414 over sqrt 2).
        run = SimpleNamespace(summaries=[{"eval_return_mean": -18.0}, {"eval_return_mean": -17.0}])
        mean, se = report.paired_change(run, [{"eval_return_mean": -17.8}, {"eval_return_mean": -16.6}])
        self.assertAlmostEqual(mean, 0.3)
        self.assertAlmostEqual(se, 0.1)

    def test_a_point_without_records_is_an_error_that_names_it(self):
        with self.assertRaisesRegex(SystemExit, "no records under results/nowhere/x"):
            report.Point("nowhere/x")




class WarmTwins(unittest.TestCase):
    def setUp(self):
        self.saved = report.Point

    def tearDown(self):
        report.Point = self.saved

    @staticmethod
    def run_of(seeds, configs):
        return SimpleNamespace(seeds=seeds, configs=configs, path="x")

    def test_a_twin_differs_from_its_warm_run_in_the_warm_up_alone(self):
        cfg = lambda warmup, lr=0.002: {"trigger": {"penalty": 0.08, "penalty_warmup": warmup},
                                        "train": {"lr": lr}}
        warm = self.run_of([0, 1], [cfg(0.3), cfg(0.3)])
        for twin, ok in (([cfg(0.0), cfg(0.0)], True),        # the warm-up alone
                         ([cfg(0.0), cfg(0.0, 0.005)], False),  # and a learning rate
                         ([cfg(0.3), cfg(0.3)], False)):        # no twin without it
            report.Point = lambda path, seeds, twin=twin: self.run_of(seeds, twin)
            if ok:
                self.assertEqual(report.warm_twin(warm, "y").configs, twin)
            else:
                with self.assertRaises(SystemExit):
                    report.warm_twin(warm, "y")

    def test_seed_lists_in_words(self):
        self.assertEqual(report.seed_list(SimpleNamespace(seeds=[3])), "seed 3")
        self.assertEqual(report.seed_list(SimpleNamespace(seeds=[0, 1, 2, 3, 4])), "seeds 0-4")
        self.assertEqual(report.seed_list(SimpleNamespace(seeds=[0, 2])), "seeds 0, 2")


class LongBudget(unittest.TestCase):
    def setUp(self):
        self.saved = report.Point, report.has_records

    def tearDown(self):
        report.Point, report.has_records = self.saved

    @staticmethod
    def cfg(steps, lr=0.002):
        return {"train": {"total_env_steps": steps, "lr": lr}, "trigger": {"mode": "learned"}}

    def test_an_always_deciding_run_ignores_the_trigger_keys_it_never_reads(self):
        always = lambda penalty, rate: {"train": {"total_env_steps": 10, "lr": 0.002},
                                        "trigger": {"mode": "always", "penalty": penalty},
                                        "model": {"trigger_init_rate": rate, "hidden": 64}}
        self.assertEqual(report.budget_free(always(0.08, 0.9)), report.budget_free(always(0.1, 0.5)))
        other = always(0.08, 0.9)
        other["model"]["hidden"] = 128
        self.assertNotEqual(report.budget_free(always(0.08, 0.9)), report.budget_free(other))
        learned = lambda penalty: {"train": {"total_env_steps": 10}, "trigger": {"mode": "learned", "penalty": penalty}}
        self.assertNotEqual(report.budget_free(learned(0.08)), report.budget_free(learned(0.1)))

    def points(self, short_configs):
        """long_budget_points() over made-up records: every long run at 20M on seeds 0 and 1, every
        10M twin with `short_configs`."""
        report.has_records = lambda path: True
        def point(path, seeds=None):
            short = not path.startswith(report.LONG)
            configs = short_configs if short else [self.cfg(20_000_000)] * 2
            return SimpleNamespace(path=path, seeds=[0, 1], configs=configs)
        report.Point = point
        return report.long_budget_points()

    def test_each_method_has_its_budgets_in_order_when_only_the_budget_differs(self):
        found = self.points([self.cfg(10_000_000)] * 2)
        self.assertEqual(sorted(found), ["et_ippo", "ippo"])
        for runs in found.values():
            self.assertEqual([steps for steps, _ in runs], [10_000_000, 20_000_000])
            self.assertTrue(runs[0][1].path.startswith("simple_spread/"))

    def test_a_twin_that_differs_in_more_than_the_budget_is_refused(self):
        with self.assertRaisesRegex(SystemExit, "with another budget"):
            self.points([self.cfg(10_000_000), self.cfg(10_000_000, lr=0.005)])


if __name__ == "__main__":
    unittest.main()
