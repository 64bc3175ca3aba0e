"""Writes docs/RESULTS.md (to stdout) from the sweep records under results/, made by scripts/results.sh.

Each sweep in configs/sweeps/ has its records in results/<sweep>/: per run <variant>/<point>/seed<S>/
with the resolved config.toml, summary.json and thinned metrics.csv, and the sweep's own tables
(sweep.csv, one row per run; sweep.md; pareto.svg), written by `etmapg sweep --record`. Every
number here comes from those files. Each sweep's table and figures are `etmapg report`'s (into
docs/report/<sweep>/), the training curves `etmapg plot`'s (into docs/results/), both run from
target/release/etmapg, which scripts/results.sh builds (or the binary ETMAPG_BIN names). The
README's summary of the results is written from the same records by --readme.

Run (from the repository root):  python3 scripts/results_report.py > docs/RESULTS.md
                                 python3 scripts/results_report.py --readme
"""

import argparse
import contextlib
import csv
import functools
import io
import json
import math
import os
import shutil
import statistics
import subprocess
import textwrap
import tomllib
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
SWEEPS = ROOT / "configs" / "sweeps"
PLOTS = ROOT / "docs" / "results"
# The binary that draws the tables and figures (`etmapg report`, `etmapg plot`).
ETMAPG = Path(os.environ.get("ETMAPG_BIN", ROOT / "target" / "release" / "etmapg"))
# Anchors measured on this machine (mpe2 1.1.1 and JaxMARL's CPU IPPO), for orientation: the
# per-agent return of each.
ANCHOR_RETURNS = {
    "simple_spread": {"the random policy (mpe2)": -26.1, "JaxMARL's IPPO after 10M env steps": -18.3},
    "simple_reference": {"the random policy": -28.5, "JaxMARL's IPPO after 10M env steps": -18.3,
                         "a hand controller told its target": -7.45},
}
ANCHORS = {name: ", ".join(f"{who} {value:g}" for who, value in anchors.items())
           for name, anchors in ANCHOR_RETURNS.items()}


def load_runs(name):
    """The rows of results/<name>/sweep.csv, numbers parsed."""
    path = RESULTS / name / "sweep.csv"
    if not path.exists():
        return []
    rows = []
    with path.open() as f:
        for row in csv.DictReader(f):
            for key, value in row.items():
                if key not in ("variant", "point", "dir"):
                    row[key] = float(value) if value not in ("", "NaN", "nan") else math.nan
            rows.append(row)
    return rows


@functools.cache
def csv_rows():
    """Every sweep.csv row under results/, by its record's directory."""
    return {row["dir"]: row for path in sorted(RESULTS.glob("*/sweep.csv"))
            for row in load_runs(path.parent.name)}


class Point:
    """The records under results/<path>/seed<S>/ (every seed there, or the seeds given), for the
    prose: each figure is a mean over the seeds, read from the sweep tables' rows where the record
    has one (the definitions `etmapg sweep` uses) and from its summary.json otherwise."""

    def __init__(self, path, seeds=None):
        dirs = sorted(d for d in (RESULTS / path).glob("seed*") if (d / "summary.json").exists()
                      and (seeds is None or int(d.name.removeprefix("seed")) in seeds))
        if not dirs:
            raise SystemExit(f"results_report: no records under results/{path}"
                             + (f" for seeds {seeds}" if seeds else ""))
        self.path = path
        self.seeds = [int(d.name.removeprefix("seed")) for d in dirs]
        self.summaries = [json.loads((d / "summary.json").read_text()) for d in dirs]
        self.rows = [csv_rows().get(str(d.relative_to(ROOT)), {}) for d in dirs]
        self.configs = [tomllib.loads((d / "config.toml").read_text()) for d in dirs]
        self.dirs = dirs
        # How the agents moved in each seed's final evaluation; None unless every seed measured it.
        motions = [s.get("eval_motion") for s in self.summaries]
        self.motions = None if None in motions else motions

    def mean(self, field):
        return statistics.mean(row[field] if field in row else summary[field]
                               for row, summary in zip(self.rows, self.summaries))

    def of_seed(self, seed):
        return Point(self.path, [seed])

    @property
    def ret(self):
        return self.mean("eval_return_mean")

    @property
    def se(self):
        """The standard error over seeds of the mean return."""
        return mean_se([s["eval_return_mean"] for s in self.summaries])[1]

    @property
    def rate(self):
        return self.mean("eval_trigger_rate")

    def every_step(self):
        """The same checkpoints deciding at every step (every_step.json) as a return with its
        standard error over seeds, `ret` and `se` as a Point has them; None unless every seed has
        one."""
        reports = self.evaluated("every_step.json", [], every_step=True)
        if reports is None:
            return None
        ret, se = mean_se([r["eval_return_mean"] for r in reports])
        return SimpleNamespace(ret=ret, se=se)

    @property
    def every(self):
        """The mean return of the same checkpoints deciding at every step (every_step.json)."""
        policy = self.every_step()
        if policy is None:
            raise SystemExit(f"results_report: results/{self.path} lacks every_step.json")
        return policy.ret

    @property
    def decisions(self):
        """The training's policy calls per agent, mean over seeds."""
        return self.mean("policy_calls") / self.configs[0]["env"]["n_agents"]

    @property
    def heard_none(self):
        """The same checkpoints evaluated with every agent hearing only itself (no_messages.json:
        `etmapg eval --set trigger.comm_graph=none`): (mean return, its standard error over seeds,
        mean trigger rate); None unless every seed has one."""
        reports = self.evaluated("no_messages.json", ["trigger.comm_graph=none"])
        if reports is None:
            return None
        ret, se = mean_se([r["eval_return_mean"] for r in reports])
        return ret, se, statistics.mean(r["eval_trigger_rate"] for r in reports)

    def metrics(self):
        """Each seed's metrics.csv rows (the record's, thinned), in seed order."""
        rows = []
        for d in self.dirs:
            with (d / "metrics.csv").open() as f:
                rows.append(list(csv.DictReader(f)))
        return rows

    def evaluated(self, name, overrides=None, every_step=False):
        """The `etmapg eval` reports in `name` beside each seed's record, made under `overrides`
        (a list of `--set` pairs; None: the ones the first seed's report names) and `--every-step`
        if `every_step`, with the run's own seed and episodes; None unless every seed has one.
        Fails if one was made otherwise."""
        paths = [d / name for d in self.dirs]
        if not all(p.exists() for p in paths):
            return None
        reports = [json.loads(p.read_text()) for p in paths]
        if overrides is None:
            overrides = reports[0].get("overrides", [])
        for report, config in zip(reports, self.configs):
            if (report.get("overrides", []) != list(overrides)
                    or report.get("every_step", False) != every_step
                    or (report["seed"], report["eval_episodes"]) != (config["train"]["seed"],
                                                                      config["train"]["eval_episodes"])):
                raise SystemExit(f"results_report: a {name} of results/{self.path} is not the "
                                 "evaluation it is named for")
        return reports

    @property
    def still_pct(self):
        """The mean over seeds of the share of agent-episodes that never leave their start
        (summary.json's eval_motion), as the prose prints it."""
        return f"{100 * statistics.mean(m['still_share'] for m in self.motions):.1f}%"

    # The figures as the prose prints them.
    r = property(lambda self: fmt(self.ret))
    r_se = property(lambda self: f"{fmt(self.ret)} +- {fmt(self.se)}")
    pct = property(lambda self: f"{fmt(100 * self.rate, 1)}%")
    rt = property(lambda self: fmt(self.rate))
    msgs = property(lambda self: fmt(self.mean("messages_per_agent_step")))


def fill(text, width=100, first="", rest=""):
    """A paragraph of prose wrapped at `width` columns (its first line led by `first`, the others
    by `rest`), never inside "N = 3" (a line that began "3." would read as a list)."""
    words = " ".join(text.split()).replace(" = ", "\0=\0")
    return textwrap.fill(words, width=width, initial_indent=first, subsequent_indent=rest,
                         break_on_hyphens=False).replace("\0", " ")


def gap_pct(a, b):
    """How far return a lies above return b, in percent of b (negative: below)."""
    return 100 * (a - b) / abs(b)


def below(a, b):
    """How far return a lies below return b, in percent of b, as the prose prints it."""
    return fmt(-gap_pct(a, b), 1)


def apart(a, b):
    """Whether two (mean, standard error) pairs differ by more than two standard errors of their
    difference."""
    return abs(a[0] - b[0]) > 2 * math.hypot(a[1], b[1])


def above(a, b):
    """Whether Point a's return is measurably above Point b's."""
    return a.ret > b.ret and apart((a.ret, a.se), (b.ret, b.se))


def errors_apart(a, b):
    """How many standard errors of their difference Point a's return lies above Point b's, as the
    prose prints it."""
    return fmt((a.ret - b.ret) / math.hypot(a.se, b.se), 1)


def mean_se(values):
    mean = statistics.mean(values)
    se = statistics.stdev(values) / math.sqrt(len(values)) if len(values) > 1 else 0.0
    return mean, se


def group(rows):
    """{(variant, point): [rows]} in first-seen order."""
    out = {}
    for row in rows:
        out.setdefault((row["variant"], row["point"]), []).append(row)
    return out


def point_stats(groups):
    """{(variant, point): ((mean, se) of the return, (mean, se) of the trigger rate)}."""
    return {key: (mean_se([r["eval_return_mean"] for r in runs]),
                  mean_se([r["eval_trigger_rate"] for r in runs]))
            for key, runs in groups.items()}


def fmt(x, digits=3):
    return f"{x:.{digits}f}"


def config_of(row):
    return tomllib.loads((ROOT / row["dir"] / "config.toml").read_text())


def describe(cfg):
    t, a, tr = cfg["train"], cfg["algo"], cfg["trigger"]
    penalty = f", penalty {tr['penalty']:g}" if tr["mode"] in ("learned", "attention") else ""
    return (f"{a['name']}, {tr['mode']}, lr {t['lr']:g}, {t['epochs']} epochs x {t['minibatches']} minibatches"
            f"{penalty}, {t['total_env_steps']:,} env steps")


def curves(name, groups, best):
    """Return and trigger-rate curves of each variant's best point, the mean over its seeds."""
    PLOTS.mkdir(parents=True, exist_ok=True)
    dirs = [ROOT / r["dir"] for key in best.values() for r in groups[key]]
    out = []
    for metric, title in [("episode_return", "return per agent"), ("trigger_rate", "trigger rate")]:
        path = PLOTS / f"{name}__{metric}.svg"
        subprocess.run([str(ETMAPG), "plot", *map(str, dirs), "--metric", metric, "--seed-mean", "--title",
                        f"{name}: {title} (each variant's best point)", "--out", str(path)],
                       check=True)
        out.append(f"![{name}: {title}](results/{path.name})")
    return out


def report_table(index, env):
    """The table of `env` in an `etmapg report` index.md."""
    lines = index.read_text().splitlines()
    start = lines.index(f"## {env}") + 1
    table = []
    for line in lines[start:]:
        if line.startswith("|"):
            table.append(line)
        elif table:
            break
    return table


def section(name):
    rows = load_runs(name)
    if not rows:
        return
    groups = group(rows)
    sweep_file = tomllib.loads((SWEEPS / f"{name}.toml").read_text())
    print(f"## Sweep `{name}`")
    print()
    print(f"Sweep file `configs/sweeps/{name}.toml`; records in `results/{name}/`. Rebuild with")
    print(f"`scripts/results.sh {name}` (trains what is missing) or `scripts/results.sh --report-only {name}`.")
    # The environments of the sweep, in the order of its records (most sweeps have one).
    envs = list(dict.fromkeys(config_of(r)["env"]["name"] for r in rows))
    if name in ANCHORS:
        print(f"Anchors: {ANCHORS[name]}.")
    print()
    stats = point_stats(groups)
    # The table is etmapg report's, with its figures: every point, in the sweep's order.
    dirs = [ROOT / r["dir"] for runs in groups.values() for r in runs]
    dirs += [d for d in (ROOT / p for p in ALSO_REPORTED.get(name, [])) if (d / "summary.json").exists()]
    report = ROOT / "docs" / "report" / name
    shutil.rmtree(report, ignore_errors=True)  # what the report writes, and nothing left over
    subprocess.run([str(ETMAPG), "report", *map(str, dirs), "--out", str(report)], check=True,
                   stderr=subprocess.DEVNULL)
    for env in envs:
        if len(envs) > 1:
            print(f"`{env}`:")
            print()
        for line in report_table(report / "index.md", env):
            print(line)
        print()
    print("From `etmapg report` (every point's figures: [docs/report/" + name + "](report/" + name
          + "/index.md)). Return: the final evaluation's per-agent return (environment reward, no")
    print("penalty), mean +- standard deviation over seeds; each seed's own evaluation has a standard error")
    print(f"of about {fmt(statistics.mean(r['eval_return_se'] for r in rows), 2)} "
          f"({int(rows[0]['eval_episodes'])} episodes). Trigger rate: events / agent-steps in the final")
    print("evaluation, forced first-step events included; inter-event times from it too. Calls and messages")
    print("per agent-step: in training. EV: the critic's explained variance, mean of the last 10 updates; KL")
    print("and clip fraction: means over the record's updates. Standard errors over seeds and the Pareto")
    print(f"front: the sweep's own table, [`results/{name}/sweep.md`](../results/{name}/sweep.md).")
    if any(config_of(r)["algo"]["name"] == "ia2c" and r["approx_kl_mean"] < 1e-9 for r in rows):
        print("IA2C's records here were trained when its KL was measured before its one gradient step, where")
        print("the policy is still the one that sampled the batch: their KL reads 0 by construction. IA2C now")
        print("measures it after the step; a retrained record shows how far each step moved the policy.")
    print()
    if name in SCALING:
        # No trade-off chart: its points would mix what is not comparable.
        text = SCALING[name]
        print(fill(text()) if callable(text) else text)
        print()
        metrics = ["return", "trigger_rate", "messages", "env_steps_per_s"]
        charts = [c for env in envs for c in report.glob(f"{env}__*__*.svg")
                  if c.stem.rsplit("__", 1)[1] in metrics]
        charts.sort(key=lambda c: (c.stem.split("__")[1], metrics.index(c.stem.rsplit("__", 1)[1])))
        for chart in charts:
            _, key, metric = chart.stem.split("__")
            print(f"![{name}: {metric.replace('_', ' ')} against {key}](report/{name}/{chart.name})")
            print()
        print(f"Every point's figures: [`etmapg report`](report/{name}/index.md).")
        print()
        return stats, sweep_file, groups
    print(f"![{name}: return against trigger rate](../results/{name}/pareto.svg)")
    print()
    best = {}
    for (variant, point), (ret, _) in stats.items():
        if variant not in best or ret[0] > stats[best[variant]][0][0]:
            best[variant] = (variant, point)
    print("Each variant's best point:")
    print()
    for variant, key in best.items():
        print(f"- `{variant}` at `{key[1]}`: {describe(config_of(groups[key][0]))}.")
    print()
    for line in curves(name, groups, best):
        print(line)
    print()
    print(f"Events of an evaluation episode, inter-event times"
          f"{', states and V' if name == 'single_integrator' else ''} and return bands over seeds for every"
          f" point: [`etmapg report`](report/{name}/index.md).")
    print()
    return stats, sweep_file, groups


# Sweeps whose points are not alternatives of one method (a point's return is not comparable
# with another's), with what their table shows: no best point, no targets.
SCALING = {
    "team_size": lambda: team_size_text(),
    "continuous": lambda: continuous_text(),
    "comm_radius": """AET-IPPO with 6 agents on a graph of distances: an agent's attention sees the messages
of the agents within the radius at the step, and a message counts once per agent that hears it.
The complete graph at the same budget is the table's `aet_ippo/n_agents=6` row, from the
`team_size` sweep. Seeds 0 and 1 for every radius and the complete graph. Training env steps/s as for
`team_size`: measured on a shared machine.""",
}


def seeds_text(sweep):
    """How many seeds the sweep's points have: by point where every variant there has the same
    count ("Three seeds at N = 6 and 10, one at N = 3 and 20"), else the common count and the
    exceptions."""
    counts = {key: len(runs) for key, runs in group(load_runs(sweep)).items()}
    words = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five"}
    name = lambda point: point.replace("n_agents=", "")
    at_point = {}
    for (_, point), n in counts.items():
        at_point.setdefault(point, set()).add(n)
    if all(len(ns) == 1 for ns in at_point.values()):
        points_of = {}
        for point, (n,) in at_point.items():
            points_of.setdefault(n, []).append(name(point))
        parts = [f"{words.get(n, n)} seed{'s' if n > 1 else ''} at N = {' and '.join(points)}"
                 for n, points in sorted(points_of.items(), reverse=True)]
        text = ", ".join(parts)
        return text[0].upper() + text[1:]
    usual = statistics.mode(counts.values())
    odd = [f"`{variant}` at N = {name(point)}: {words.get(n, n)}"
           for (variant, point), n in counts.items() if n != usual]
    many = f"{words.get(usual, usual)} seed{'s' if usual > 1 else ''} each".capitalize()
    return many + (f" ({'; '.join(odd)})" if odd else "")


def seeds_of(*points):
    """The seed counts of `points`, as the prose prints them ("3 seeds each", "seeds 3, 3 and 1")."""
    counts = [len(p.seeds) for p in points]
    if len(set(counts)) == 1:
        return f"{counts[0]} seed{'s' if counts[0] > 1 else ''} each"
    return "seeds " + ", ".join(map(str, counts[:-1])) + f" and {counts[-1]}"


def team_size_text():
    """What the team_size table shows, each figure from its records."""
    at = lambda variant, n: Point(f"team_size/{variant}/n_agents={n}")
    ippo = {n: at("ippo", n) for n in (3, 6, 10, 20)}
    et = {n: at("et_ippo", n) for n in (3, 6, 10, 20)}
    aet = {n: at("aet_ippo", n) for n in (3, 6, 10, 20)}
    radius = {n: at("aet_ippo_radius", n) for n in (10, 20)}
    mid = (6, 10)
    gap = {n: max(ippo[n].ret - et[n].ret, ippo[n].ret - aet[n].ret) for n in mid}
    rates = [100 * p.rate for n in mid for p in (et[n], aet[n])]
    counts = {label(v): (len(p[20].seeds), len(p[10].seeds)) for v, p in (("ippo", ippo), ("et_ippo", et))}
    pair_seeds = ("one seed each" if all(c == (1, 1) for c in counts.values())
                  else "seeds at N = 20 and 10: " + ", ".join(f"{who} {a} and {b}" for who, (a, b) in counts.items()))
    fewer = lambda n: fmt(aet[n].mean("messages_per_agent_step")
                          / radius[n].mean("messages_per_agent_step"), 1)
    saving = (": the saving in messages grows with the team" if float(fewer(20)) > float(fewer(10))
              else "")
    return f"""The points differ in the number of agents, whose returns are not comparable (the team
reward sums the distance over N landmarks, and collisions grow with N): compare methods within one
N. {seeds_text("team_size")}, at 5M env steps, half the `simple_spread` sweep's budget.
What the table shows: at N = 6 and 10, ET-IPPO and AET-IPPO come within {fmt(gap[6], 1)} and {fmt(gap[10], 1)} of
IPPO's return at {min(rates):.0f}-{max(rates):.0f}% of its decisions (ET-IPPO at N = 10: {et[10].r} against IPPO's
{ippo[10].r}); at N = 3 and this half budget the gap is larger (ET-IPPO {et[3].r} and AET-IPPO {aet[3].r}
against IPPO's {ippo[3].r}), where the `simple_spread` sweep's 10M runs come closer: the event-triggered
runs need the longer budget at N = 3. At N = 10 AET-IPPO hearing only the agents within 0.5 returns
{radius[10].r} at {radius[10].pct} ({level(radius[10], aet[10], "the complete graph's")} {aet[10].r} at {aet[10].pct}
and {level(radius[10], ippo[10], "IPPO's")} {ippo[10].r}, {seeds_of(radius[10], aet[10], ippo[10])}) with {radius[10].msgs} messages per agent-step against the complete graph's
{aet[10].msgs}, {fewer(10)} times fewer. At N = 20 ET-IPPO falls {fmt(ippo[20].ret - et[20].ret, 1)} behind IPPO (IPPO
{ippo[20].r}, ET-IPPO {et[20].r}) deciding at {et[20].pct} of the agent-steps in the evaluation, against
{fmt(ippo[10].ret - et[10].ret, 1)} behind at {et[10].pct} at N = 10 ({pair_seeds}), at the penalty tuned for N = 3 (the same 0.08
per event); no other penalty was tried at N = 20. AET-IPPO at N = 20 returns {aet[20].r} deciding at {aet[20].pct}
({side_of(aet[20], Point(et[20].path, aet[20].seeds))} ET-IPPO, {side_of(aet[20], Point(ippo[20].path, aet[20].seeds))} IPPO on {seed_list(aet[20])}), with {aet[20].msgs} messages per agent-step
on the complete graph. On the range-limited graph at N = 20 AET-IPPO returns {radius[20].r} deciding at
{radius[20].pct} ({side_of(radius[20], aet[20])} the complete graph) with {radius[20].msgs} messages per
agent-step, {fewer(20)} times fewer{saving}.
Training env steps/s were measured with other trainings and builds sharing the machine's two
cores: they show the trend, not the speed (docs/BENCHMARKS.md has the speed)."""


def continuous_text():
    """What the continuous table shows, each figure from its records (and the holding sweep's)."""
    at = lambda point: Point(f"continuous/{point}")
    spread, spread_10m = at("spread_ippo/default"), at("spread_ippo/total_env_steps=10000000")
    et_spread = {p: at(f"spread_et_ippo/{q}") for p, q in
                 ((0.08, "default"), (0.04, "penalty=0.04"), (0.16, "penalty=0.16"))}
    et_spread_10m = at("spread_et_ippo/total_env_steps=10000000")
    discrete = Point("simple_spread/ippo/lr=0.002")
    held = Point("holding/continuous_et_ippo/total_env_steps=3000000")
    early = Point("holding/continuous_ippo/total_env_steps=1000000")
    ippo, mappo, ia2c = (at(f"integrator_{a}/default") for a in ("ippo", "mappo", "ia2c"))
    et = {p: at(f"integrator_et_ippo/{q}") for p, q in
          ((0.005, "default"), (0.02, "penalty=0.02"), (0.05, "penalty=0.05"))}
    defaults = [at(f"integrator_{v}/default").rate for v in
                ("et_ippo", "et_mappo", "et_ia2c", "aet_ippo")]
    et_mappo, aet_ippo, et_ia2c = (at(f"integrator_{v}/penalty=0.05")
                                   for v in ("et_mappo", "aet_ippo", "et_ia2c"))
    discrete_int = Point("single_integrator/ippo/default")
    discrete_et = Point("single_integrator/et_ippo/default")
    return f"""IPPO and ET-IPPO with continuous actions (a Gaussian policy with a state-independent
standard deviation, docs/ALGORITHM.md section 2), 3 seeds, the rows of two environments (so the
sweep table's Pareto front, which mixes them, means nothing here). Every record here was trained
after the entropy bonus of a continuous action stopped paying for standard deviations above 1
(docs/ALGORITHM.md): before, the bonus had driven `simple_spread`'s standard deviations towards
500 by 10M env steps, the applied actions hardly depended on the means, and continuous IPPO
stopped improving after 3M (-10.131 at 10M in the records of commit 3761db9, since replaced).
Now continuous IPPO on `simple_spread` returns {spread.r} at 3M and {spread_10m.r} at 10M
({side_of(spread_10m, discrete)} the discrete sweep's IPPO, {discrete.r}). ET-IPPO at the discrete
config's penalty of 0.08 returns {et_spread[0.08].r} deciding at {et_spread[0.08].pct} at 3M (at half that
penalty {et_spread[0.04].r} at {et_spread[0.04].pct}, at twice it {et_spread[0.16].r} at {et_spread[0.16].pct}: one
front, no point near IPPO's return at a low rate) and {et_spread_10m.r} deciding at {et_spread_10m.pct} at 10M:
the gap to IPPO, which the cap closed for IPPO itself, stays for the learned trigger at this penalty.
The holding section above splits that gap at 3M: the holds cost {fmt(held.every - held.ret)} of it, and
ET-IPPO's action policy, which learns only from its decisions, returns at every step
{"more" if held.every > early.ret else "less"} than IPPO after as many decisions ({fmt(held.every)} against
{early.r} at 1M env steps). On the integrator chain, at the discrete configs' 500k env steps, IPPO
returns {ippo.r} (the discrete sweep's IPPO {discrete_int.r}). At the discrete configs' penalty of 0.005
ET-IPPO returns {et[0.005].r} but decides again at {et[0.005].pct} of the agent-steps, where the discrete
ET-IPPO decides at {discrete_et.pct}: with a continuous velocity a held action keeps moving x, and a new
decision is a fresh noisy draw, so holding is worth little against so small a penalty. At 0.05 the
trigger learns to hold: ET-IPPO returns {et[0.05].r} at {et[0.05].pct}, {below(et[0.05].ret, ippo.ret)}% below
continuous IPPO, and at 0.02 {et[0.02].r} at {et[0.02].pct}. The other algorithms on the continuous
integrator behave as ET-IPPO does: at their default penalties their triggers fire at
{100 * min(defaults):.0f}-{100 * max(defaults):.0f}% of the agent-steps, at 0.05 they hold. ET-MAPPO returns
{et_mappo.r} at {et_mappo.pct} against MAPPO's {mappo.r} ({below(et_mappo.ret, mappo.ret)}% below), AET-IPPO
{aet_ippo.r} at {aet_ippo.pct} against IPPO's {ippo.r} ({below(aet_ippo.ret, ippo.ret)}% below). IA2C learns
less in this budget with continuous actions ({ia2c.r}), and ET-IA2C at 0.05 returns {et_ia2c.r} at
{et_ia2c.pct}, {below(et_ia2c.ret, ia2c.ret)}% below it."""


def seeds_each(a, b):
    """How many seeds two points have, in words: "3 seeds each", or "3 and 1 seeds"."""
    n, m = len(a.seeds), len(b.seeds)
    return f"{n} seeds each" if n == m else f"{n} and {m} seeds"


def side_of(a, b):
    return "ahead of" if a.ret > b.ret else "behind"


# Records of other sweeps that a sweep's table and figures show beside its own points
# (results/<sweep>/<variant>/<point>/seed<S>). The holding table's IPPO at ET-IPPO's 10M env steps
# is the simple_spread sweep's, the same config on the seeds the holding sweep has; the every_step
# table's ET-IPPO without instances deciding at every step, and its IPPO, are the holding sweep's.
ALSO_REPORTED = {
    "comm_radius": [f"results/team_size/aet_ippo/n_agents=6/seed{s}" for s in (0, 1)],
    "holding": [f"results/simple_spread/ippo/lr=0.002/seed{s}" for s in (0, 1, 2)],
    "every_step": [f"results/holding/{variant}/total_env_steps={steps}/seed{s}"
                   for variant, steps in (("et_ippo", 3000000), ("ippo", 3000000),
                                          ("et_ippo", 10000000))
                   for s in (0, 1, 2)],
}


# The learning targets (10M env steps on the MPE tasks, the sweeps' budgets elsewhere), per
# sweep: (variant, what it is measured against, how). "within5" is a return within 5% of the best
# point of the other variant; "atleast" is a return at least the other's, both at rate <= 0.3.
RATE_CAP = 0.3
TARGETS = {
    "simple_spread": [("et_ippo", "ippo", "within5"), ("aet_ippo", "et_ippo", "atleast")],
    "simple_reference": [("aet_ippo", "ippo", "within5"), ("et_ippo", "ippo", "within5")],
    "single_integrator": [(f"{mode}{algo}", algo, "within5")
                          for algo in ("ippo", "mappo", "ia2c") for mode in ("et_", "aet_")],
    "matrix_game": [("et_ippo", "ippo", "within5"), ("aet_ippo", "ippo", "within5")],
}
LABELS = {"ippo": "IPPO", "mappo": "MAPPO", "ia2c": "IA2C"}


def label(variant):
    mode, _, algo = variant.rpartition("_")
    return f"{mode.upper()}-{LABELS[algo]}" if mode else LABELS[variant]


def matched(groups, a, b):
    """Points a and b over the seeds both have: (return of a, rate of a, return of b, rate of b,
    the seeds), each return a (mean, standard error) pair; every seed of either when they share
    none."""
    seeds_a = {int(r["seed"]) for r in groups[a]}
    seeds_b = {int(r["seed"]) for r in groups[b]}
    common = seeds_a & seeds_b or seeds_a | seeds_b
    pick = lambda key: [r for r in groups[key] if int(r["seed"]) in common]
    ret = lambda key: mean_se([r["eval_return_mean"] for r in pick(key)])
    rate = lambda key: statistics.mean(r["eval_trigger_rate"] for r in pick(key))
    return ret(a), rate(a), ret(b), rate(b), sorted(common)


def targets(name, stats, groups):
    """The sweep's learning targets, met or not, from its points: each comparison over the seeds
    both points have, so that methods are compared on the same seeds."""
    wanted = TARGETS.get(name, [])

    def best(variant, cap=None):
        points = [(ret, rate, key) for key, (ret, rate) in stats.items()
                  if key[0] == variant and (cap is None or rate[0] <= cap)]
        return max(points, key=lambda x: x[0][0]) if points else None

    rows = [(v, other, how) for v, other, how in wanted if best(v) and best(other)]
    met = []  # (variant, other, its point or None, the gap in %, met or not): the README's summary
    if not rows:
        return met
    print(f"### {name} against the targets (same update for every method)")
    print()
    print(f"Each triggered variant's best point at trigger rate <= {RATE_CAP} against the best point of")
    print("what it is compared with, both over the seeds they share (a point with more seeds than the")
    print("other enters with those only); a miss also shows the variant's best point at any rate.")
    print()
    print("| target | met | measured | against |")
    print("|---|---|---|---|")
    for variant, other, how in rows:
        ref = best(other, None if how == "within5" else RATE_CAP) or best(other)
        got = best(variant, RATE_CAP)
        if how == "within5":
            goal = f"{label(variant)} within 5% of the best {label(other)} at rate <= {RATE_CAP}"
        else:
            goal = f"{label(variant)} at least as good as {label(other)} at rate <= {RATE_CAP}"

        def compare(point):
            """The row's measured and against cells, and whether the goal is met."""
            ret, rate, ref_ret, ref_rate, seeds = matched(groups, point[2], ref[2])
            base = ref_ret[0]
            bar = base - 0.05 * abs(base) if how == "within5" else base
            gap = gap_pct(ret[0], base)
            on = f"seeds {','.join(map(str, seeds))}"
            measured = (f"{fmt(ret[0])} +- {fmt(ret[1])} at rate {fmt(rate)} (`{point[2][1]}`), "
                        f"{fmt(gap, 1)}%")
            against = f"{fmt(base)} +- {fmt(ref_ret[1])} at rate {fmt(ref_rate)} (`{ref[2][1]}`), {on}"
            return measured, against, ret[0] >= bar, gap

        if got is None:
            _, against, _, _ = compare(ref)
            print(f"| {goal} | no | no point at rate <= {RATE_CAP} | {against} |")
            met.append((variant, other, None, None, False))
        else:
            measured, against, ok, gap = compare(got)
            print(f"| {goal} | {'yes' if ok else 'no'} | {measured} | {against} |")
            met.append((variant, other, got[2], gap, ok))
            if ok:
                continue
        measured, against, _, _ = compare(best(variant))
        print(f"| (context) {label(variant)}'s best at any rate | - | {measured} | {against} |")
    print()
    tried = TRIED.get(name)
    if tried:
        print(fill(tried()))
        print()
    return met


def chosen(groups, variant, cap=None):
    """The point of `variant` with the best mean return (at trigger rate <= cap if given)."""
    def mean(key, field):
        return statistics.mean(r[field] for r in groups[key])
    keys = [k for k in groups if k[0] == variant
            and (cap is None or mean(k, "eval_trigger_rate") <= cap)]
    return max(keys, key=lambda k: mean(k, "eval_return_mean")) if keys else None


def claims(all_groups):
    """The paper's claims beside what the records here measure, each number from the records."""
    mean = lambda groups, key, field: statistics.mean(r[field] for r in groups[key])
    rows = []
    figures = {}  # what the README's summary quotes

    def pairs(name, variants, base):
        """(groups, each triggered variant's chosen point, the baseline's best), or None."""
        groups = all_groups.get(name)
        ref = chosen(groups, base) if groups else None
        if ref is None:
            return None
        return groups, [(v, chosen(groups, v, RATE_CAP)) for v in variants], ref

    def fewer(name, variants, base, field):
        found = pairs(name, variants, base)
        if found is None:
            return None
        groups, keys, ref = found
        return [(label(v), 100 * (1 - mean(groups, key, field) / mean(groups, ref, field)))
                for v, key in keys if key]

    def gaps(name, variants, base):
        found = pairs(name, variants, base)
        if found is None:
            return None
        groups, keys, ref = found
        out = []
        for v, key in keys:
            if key:
                ret, rate, ref_ret, _, seeds = matched(groups, key, ref)
                out.append((label(v), 100 * (ret[0] - ref_ret[0]) / abs(ref_ret[0]), rate, seeds))
        return out

    def listing(items, unit):
        return "; ".join(f"{who} {fmt(x, 1)}{unit}" for who, x in items)

    def gap_listing(items):
        return "; ".join(f"{who} {fmt(g, 1)}% at rate {fmt(rate)} (seeds {','.join(map(str, seeds))})"
                         for who, g, rate, seeds in items)

    trig = ["et_ippo", "aet_ippo"]
    events = fewer("single_integrator", trig, "ippo", "eval_trigger_rate")
    if events:
        worst = min(x for _, x in events)
        figures["integrator_cut"] = worst
        rows.append(("Integrator: ET-MAPG and AET-MAPG reduce triggering events by at least 60%",
                     f"{listing(events, '%')} fewer decisions than IPPO in evaluation",
                     "holds, by more" if worst > 60 else "does not hold"))
    g = gaps("single_integrator", trig, "ippo")
    if g:
        rows.append(("Integrator: both match IPPO's performance", gap_listing(g),
                     "holds" if all(abs(x) < 1 for _, x, _, _ in g) else "does not hold"))
    g = gaps("matrix_game", trig, "ippo")
    if g:
        rows.append(("Matrix game: comparable to IPPO, slightly lower", gap_listing(g),
                     "holds" if all(-5 < x <= 0.5 for _, x, _, _ in g) else "does not hold"))
    for name in ("simple_reference", "simple_spread"):
        g = gaps(name, trig, "ippo")
        if g:
            by = dict((who, x) for who, x, _, _ in g)
            et, aet = by.get("ET-IPPO"), by.get("AET-IPPO")
            holds = et is not None and aet is not None and et > -5 and aet > -5 and aet >= et
            short = [who for who, x in by.items() if x <= -5]
            figures[name] = by
            # A method with no point at rate <= RATE_CAP has no gap to list.
            capless = [label(v) for v in trig if chosen(all_groups[name], v, RATE_CAP) is None]
            figures[f"{name}_capless"] = capless
            verdict = ("holds" if holds else
                       f"does not hold for {' and '.join(short)} (more than 5% below IPPO)"
                       + ("" if len(short) + len(capless) == len(trig) else "; holds for the other")
                       if short else "partly: both within 5% of IPPO, AET-IPPO not above ET-IPPO"
                       if not capless else f"partly: {' and '.join(by)} within 5% of IPPO")
            verdict += "".join(f"; {who} has no point at rate <= {RATE_CAP}" for who in capless)
            listed = gap_listing(g) + "".join(f"; {who}: no point at rate <= {RATE_CAP}" for who in capless)
            rows.append((f"`{name}`: ET-MAPG slightly below IPPO, AET-MAPG matches it and is the most "
                         "resource-efficient", listed, verdict))
    saved = []
    for name, groups in all_groups.items():
        for variant in sorted({k[0] for k in groups}):
            if "_" not in variant:
                continue
            base = variant.rpartition("_")[2]
            if not chosen(groups, base):
                continue
            key = chosen(groups, variant, RATE_CAP)
            if key:
                cut = 100 * (1 - mean(groups, key, "policy_calls_per_agent_step")
                             / mean(groups, chosen(groups, base), "policy_calls_per_agent_step"))
                saved.append((f"{label(variant)} on `{name}`", cut))
    if saved:
        low, high = min(saved, key=lambda x: x[1]), max(saved, key=lambda x: x[1])
        figures["saved"] = (low[1], high[1])
        rows.append(("Computation (policy evaluations) cut by up to 50%",
                     f"policy-server calls per agent-step in training, each triggered method's best "
                     f"point at rate <= {RATE_CAP}: from {fmt(low[1], 1)}% fewer ({low[0]}) to "
                     f"{fmt(high[1], 1)}% fewer ({high[0]})",
                     "holds, by more" if low[1] > 50 else "holds for some: " +
                     ", ".join(w for w, x in saved if x < 50) + " save less than 50%"))
    ia2c = fewer("single_integrator", ["et_ia2c", "aet_ia2c"], "ia2c", "eval_trigger_rate")
    if ia2c:
        rows.append(("IA2C ablation: over 50% reduction in communication (decisions)",
                     f"{listing(ia2c, '%')} fewer decisions than IA2C in evaluation",
                     "holds, by more" if min(x for _, x in ia2c) > 50 else "does not hold"))
    if not rows:
        return figures
    print("## The paper's claims against these records")
    print()
    print("Each claim of the paper beside what the records here measure: the triggered methods at")
    print(f"their best point at trigger rate <= {RATE_CAP}, the baseline at its best point, returns")
    print("compared on the seeds both have. Where the project does better or worse, the verdict says so.")
    print()
    print("| the paper says | measured here | verdict |")
    print("|---|---|---|")
    for claim, measured, verdict in rows:
        print(f"| {claim} | {measured} | {verdict} |")
    print()
    return figures


# What was tried where a target is missed, each worded from the records.
TRIED = {
    "simple_spread": lambda: spread_tried_text(),
    "simple_reference": lambda: reference_tried_text(),
    "single_integrator": lambda: """IA2C takes one gradient step per batch, and at IPPO's penalty (0.005)
its trigger barely holds (the `penalty=0.005` rows); from 0.02, now the integrator's IA2C default,
the trigger holds and the targets are met.""",
}


def level(a, b, name):
    """a against b in words: level with b when they differ by less than two standard errors."""
    if not apart((a.ret, a.se), (b.ret, b.se)):
        return f"level with {name}"
    return f"{'above' if a.ret > b.ret else 'below'} {name}"


# Runs outside the sweeps' comparisons that the prose reads (their own sweep files: the
# simple_spread sweep's triggered points without the penalty warm-up, docs/ALGORITHM.md section
# 3; AET-IPPO at half its learning rate and with twice its action-entropy bonus, each a single
# point against the every_step sweep's AET-IPPO runs).
WARMUP = "no_warmup"
AET_LR = "aet_lr"
AET_ENTROPY = "aet_entropy"


def late_mean(point, key):
    """The mean over `point`'s seeds of `key` over the second half of each record's metrics.csv."""
    means = []
    for rows in point.metrics():
        values = [float(row[key]) for row in rows]
        means.append(statistics.mean(values[len(values) // 2:]))
    return statistics.mean(means)


def only_point(sweep, variant):
    """The one point of `variant` in `sweep`'s records, as a Point."""
    (point,) = [d.name for d in (RESULTS / sweep / variant).iterdir() if d.is_dir()]
    return Point(f"{sweep}/{variant}/{point}")


def aet_lr_text():
    """AET-IPPO at half its learning rate against its runs at the config's, each figure from the
    records; empty until the sweep has records."""
    if not (RESULTS / AET_LR / "sweep.csv").exists():
        return ""
    half = only_point(AET_LR, "aet_ippo")
    full = Point(f"{EVERY_STEP}/aet_ippo/every_step_share=0", half.seeds)
    et = Point(f"{HOLDING}/et_ippo/total_env_steps=3000000", half.seeds)
    lr = {a: a.configs[0]["train"]["lr"] for a in (half, full)}
    steps = half.configs[0]["train"]["total_env_steps"] / 1e6
    kl = {a: fmt(a.mean("approx_kl_mean"), 4) for a in (half, full, et)}
    entropy = {a: fmt(late_mean(a, "action_entropy"), 2) for a in (half, full, et)}
    return (f"AET-IPPO's approximate KL per update runs at {kl[full]} against ET-IPPO's {kl[et]} "
            f"under the same update ({steps:g}M env steps, seeds {', '.join(map(str, half.seeds))}: the "
            f"`every_step` sweep's runs without the share and the `{HOLDING}` sweep's), and its action "
            f"entropy over the second half of the run is lower ({entropy[full]} against {entropy[et]}). "
            f"At half the learning rate (sweep `{AET_LR}`, {lr[half]:g} against {lr[full]:g}) the KL falls "
            f"to {kl[half]}, but the entropy falls further ({entropy[half]}) and the return is "
            f"{half.r_se} at rate {half.rt} against {full.r_se} at {full.rt}, "
            f"{level(half, full, f'the runs at {lr[full]:g}')}: the larger steps are not what holds "
            "AET-IPPO back. " + aet_entropy_text(full))


def aet_entropy_text(base):
    """AET-IPPO with a larger action-entropy bonus against `base` (the config's), from the
    records; empty until the sweep has records."""
    if not (RESULTS / AET_ENTROPY / "sweep.csv").exists():
        return ""
    more = only_point(AET_ENTROPY, "aet_ippo")
    base = Point(base.path, more.seeds)
    coef = {a: a.configs[0]["algo"]["ent_coef"] for a in (more, base)}
    late = {a: late_mean(a, "action_entropy") for a in (more, base)}
    if not apart((more.ret, more.se), (base.ret, base.se)):
        kept = "keeping the entropy up" if late[more] > late[base] else "the larger bonus"
        verdict = f"{kept} does not make it learn measurably faster"
    elif more.ret > base.ret:
        verdict = "the entropy's fall is part of what holds it back"
    else:
        verdict = "a larger bonus costs return here"
    times = {2: "twice", 3: "three times"}.get(coef[more] / coef[base], f"{coef[more] / coef[base]:g} times")
    return (f"With {times} the action-entropy bonus (sweep `{AET_ENTROPY}`, "
            f"{coef[more]:g} against {coef[base]:g}, seeds {', '.join(map(str, more.seeds))}) its late "
            f"entropy is {fmt(late[more], 2)} (against {fmt(late[base], 2)}) and it returns {more.r_se} at rate "
            f"{more.rt}, {level(more, base, f'the runs at {coef[base]:g}')}: {verdict}. ")


def spread_tried_text():
    """What was tried on simple_spread for the misses, each figure from the records."""
    ippo = Point("simple_spread/ippo/lr=0.002")
    et = {q: Point(f"simple_spread/et_ippo/lr=0.002_penalty={q}") for q in ("0.04", "0.08")}
    aet = {q: Point(f"simple_spread/aet_ippo/lr=0.002_penalty={q}") for q in ("0.04", "0.08")}
    mappo, et_mappo = Point("simple_spread/mappo/default"), Point("simple_spread/et_mappo/default")
    # The penalty IPPO's always-deciding policy would pay at ET-IPPO's penalty: every event but the
    # episode's unpenalised ones, whose number per episode ET-IPPO's own record gives.
    low = et["0.04"]
    penalty = low.configs[0]["trigger"]["penalty"]
    steps = low.configs[0]["env"]["max_cycles"]
    events = low.rate * steps
    free = events - (low.ret - low.mean("eval_penalised_return_mean")) / penalty
    ippo_penalised = ippo.ret - penalty * (steps - free)
    text = "What was tried for the misses: the sweep's learning rates and penalties. "
    text += warmup_text()
    text += aet_lr_text()
    scored = low.mean("eval_penalised_return_mean")
    text += (f"What the runs show: at penalty {penalty:g} the learned policy's penalised return "
             f"({fmt(scored)}) is {'below' if scored < ippo_penalised else 'above'} the penalised "
             f"return IPPO's always-deciding policy would have ({fmt(ippo_penalised)})"
             + (": under its own penalty the trained trigger scores less than deciding at every step "
                "would, so it holds where a decision would pay. " if scored < ippo_penalised else
                ": under its own penalty the trained trigger's holds pay. "))
    aet_ahead = above(aet["0.08"], et["0.08"])
    if not aet_ahead:
        text += ("On this task every agent already observes the others' positions, so AET's message "
                 "adds little and its attention is one more thing to learn at the same budget")
    else:
        text += f"AET-IPPO at penalty 0.08 is above ET-IPPO here ({aet['0.08'].r} against {et['0.08'].r})"
    if aet["0.08"].se > et["0.08"].se:
        text += (f" (its seeds also vary more: a standard error of {fmt(aet['0.08'].se)} at penalty 0.08 "
                 f"against ET-IPPO's {fmt(et['0.08'].se)})")
    found = hidden_points()
    if found:
        h_et, h_aet = found[0]["et_ippo"][0], found[0]["aet_ippo"][0]
        if not above(h_aet, h_et):
            steps = h_aet.configs[0]["train"]["total_env_steps"]
            text += ("; but with those positions hidden, so that only the messages carry them (the "
                     f"section on hidden positions, below), AET-IPPO is {'' if aet_ahead else 'still '}"
                     f"not above ET-IPPO at {steps / 1e6:g}M env steps")
            long = hidden_settings(found[0]).get("total_env_steps", {})
            if "et_ippo" in long and "aet_ippo" in long:
                l_et, l_aet = long["et_ippo"][0], long["aet_ippo"][0]
                more = l_aet.configs[0]["train"]["total_env_steps"]
                if above(l_aet, l_et):
                    text += f" (at {more / 1e6:g}M it is: {l_aet.r} against {l_et.r})"
                else:
                    text += f", nor at {more / 1e6:g}M"
    text += ". " + observed_message_id_text()
    text += (f"The MAPPO ablation ({len(mappo.seeds)} seeds each, the same update): MAPPO "
             f"{mappo.r_se}, {level(mappo, ippo, 'IPPO')}; ET-MAPPO {et_mappo.r_se} at rate "
             f"{et_mappo.rt}, {below(et_mappo.ret, mappo.ret)}% below MAPPO. A centralised critic on the "
             "global state does not close the gap. Where the gap comes from is measured in the holding "
             "section below: most of it is what the action policy, which learns only from its "
             "decisions, has not yet learned, not the holds.")
    return text


def warmup_pairs():
    """Each of the simple_spread sweep's triggered points (the penalty ramped up, a learned
    trigger's default) beside its twin of the no_warmup sweep on the same seeds (the penalty at its
    full value from the start): [(variant, point, warm, without)], in the simple_spread sweep's
    order. Fails unless each pair differs in the warm-up alone."""
    twins = group(load_runs(WARMUP)).keys()
    pairs = []
    for variant, point in group(load_runs("simple_spread")).keys():
        if (variant, point) not in twins:
            continue
        warm = Point(f"simple_spread/{variant}/{point}")
        pairs.append((variant, point, warm, warm_twin(warm, f"{WARMUP}/{variant}/{point}")))
    ramps = {c["trigger"]["penalty_warmup"] for _, _, w, _ in pairs for c in w.configs}
    if len(ramps) > 1:
        raise SystemExit("results_report: the simple_spread sweep's triggered records differ in warm-up")
    return pairs


def warm_twin(warm, path):
    """The records under results/<path> on `warm`'s seeds, which must be `warm`'s runs without the
    penalty warm-up (everything else the same, seed for seed)."""
    same = Point(path, warm.seeds)
    strip = lambda c: without_keys(c, "trigger", ("penalty_warmup",))
    if (same.seeds != warm.seeds
            or any(strip(w) != strip(o) for w, o in zip(warm.configs, same.configs))
            or any(o["trigger"].get("penalty_warmup", 0) != 0 for o in same.configs)
            or any(w["trigger"]["penalty_warmup"] <= 0 for w in warm.configs)):
        raise SystemExit(f"results_report: results/{same.path} is not results/{warm.path} "
                         "without the penalty warm-up")
    return same


# The warm-up on the other tasks: the warmup_tasks sweep's variants are `<task>_<method>`, each
# the method's default point of the task's own sweep (whose records pin the warm-up to 0).
WARMUP_TASKS = "warmup_tasks"
WARMUP_TASK_SWEEPS = {"game": "matrix_game", "integrator": "single_integrator",
                      "reference": "simple_reference"}


def warmup_task_pairs():
    """The warmup_tasks sweep's points beside their twins without the warm-up: [(sweep, method,
    point, warm, without)] ([] without records)."""
    pairs = []
    for variant, point in group(load_runs(WARMUP_TASKS)).keys():
        prefix, _, method = variant.partition("_")
        sweep = WARMUP_TASK_SWEEPS[prefix]
        warm = Point(f"{WARMUP_TASKS}/{variant}/{point}")
        pairs.append((sweep, method, point, warm, warm_twin(warm, f"{sweep}/{method}/{point}")))
    return pairs


def warmup_section():
    """Every run trained with the penalty warm-up beside its twin without it, in one table."""
    rows = ([("simple_spread", v, q, w, o) for v, q, w, o in warmup_pairs()]
            + warmup_task_pairs())
    if not rows:
        return
    ramps = {c["trigger"]["penalty_warmup"] for *_, warm, _ in rows for c in warm.configs}
    if len(ramps) != 1:
        raise SystemExit(f"results_report: the warm-up runs differ in warm-up: {sorted(ramps)}")
    ramp = ramps.pop()
    print("## The penalty warm-up, a learned trigger's default")
    print()
    print(fill(f"""A learned trigger ramps its penalty up from 0 over the first {100 * ramp:g}% of the env
steps unless its config says otherwise (`trigger.penalty_warmup`, docs/ALGORITHM.md section 3).
With the others' positions hidden and the full penalty from the first update, the trigger drops
most of its decisions in the first tenth of a run, before the action head can use them, and the run
ends below its own objective (the section on hidden positions, below, measures it). Each row is a
point trained with the default (the `simple_spread` sweep's, and for the other tasks the
`{WARMUP_TASKS}` sweep's) beside its twin without the warm-up (sweep `{WARMUP}`, and the tasks' own
sweeps, whose records pin it to 0), the same config and seeds otherwise. Levels as elsewhere here:
a difference is measured when it exceeds two standard errors of the difference."""))
    print()
    print("| task | method | point | seeds | with the warm-up (rate) | without (rate) | difference |")
    print("|---|---|---|---|---|---|---|")
    verdicts = []
    for sweep, method, point, warm, same in rows:
        word = warmup_change(warm, same)
        verdicts.append(word)
        print(f"| `{sweep}` | {label(method)} | `{point}` | {len(warm.seeds)} | {warm.r_se} ({warm.rt}) | "
              f"{same.r_se} ({same.rt}) | {signed(warm.ret - same.ret)} ({word}) |")
    print()
    counted = [v for v in verdicts if v != "-"]
    print(fill(f"""Of the {len(counted)} rows with several seeds the warm-up is above its twin in
{counted.count("above")}, level in {counted.count("level")} and below in {counted.count("below")}."""))
    print()


def warmup_change(warm, same):
    """A warm-up run against its twin without it: "above", "below" or "level", and "-" for a
    single seed (too few to tell)."""
    if len(warm.seeds) == 1:
        return "-"
    return "above" if above(warm, same) else "below" if above(same, warm) else "level"


def seed_list(a):
    """Point a's seeds in words: "seed 0", "seeds 0-4", "seeds 0, 2"."""
    if len(a.seeds) == 1:
        return f"seed {a.seeds[0]}"
    if a.seeds == list(range(a.seeds[0], a.seeds[-1] + 1)):
        return f"seeds {a.seeds[0]}-{a.seeds[-1]}"
    return "seeds " + ", ".join(map(str, a.seeds))


def warmup_text():
    """The simple_spread sweep's triggered runs, which ramp the penalty up, against their twins
    without the ramp (sweep `no_warmup`), a paragraph ("" without the twins)."""
    pairs = warmup_pairs()
    if not pairs:
        return ""
    parts = []
    for variant, point, warm, same in pairs:
        if len(warm.seeds) == 1:
            parts.append(f"{label(variant)} at `{point}` ({seed_list(warm)}) {warm.r} at rate {warm.rt} "
                         f"against {same.r} at {same.rt}")
        else:
            parts.append(f"{label(variant)} at `{point}` ({seed_list(warm)}) {warm.r_se} at rate "
                         f"{warm.rt} against {same.r_se} at {same.rt}, {level(warm, same, 'the runs without')}")
    several = [(v, q, w, o) for v, q, w, o in pairs if len(w.seeds) > 1]
    lifted = [f"{label(v)} at `{q}`" for v, q, w, o in several if warmup_change(w, o) == "above"]
    cost = [f"{label(v)} at `{q}`" for v, q, w, o in several if warmup_change(w, o) == "below"]
    verdict = ("one seed each, too few to tell" if not several
               else "; ".join(filter(None, (
                   f"the ramp lifts {', '.join(lifted)}" if lifted else "",
                   f"it costs {', '.join(cost)}" if cost else "",
                   "elsewhere the two are level" if len(lifted) + len(cost) < len(several) else "")))
               if lifted or cost else "no measurable difference where several seeds were run")
    ramp = pairs[0][2].configs[0]["trigger"]["penalty_warmup"]
    return (f"Every triggered run of this sweep ramps the penalty up from 0 over the first "
            f"{100 * ramp:.0f}% of the env steps, a learned trigger's default (docs/ALGORITHM.md "
            f"section 3). Their twins without the ramp, the penalty at its full value from the first "
            f"update (sweep `{WARMUP}`, the same points and seeds): " + "; ".join(parts)
            + f": {verdict}. ")


def warmup_brief():
    """The simple_spread sweep's triggered points against their twins without the warm-up, where
    several seeds were run, a sentence for the README ("" without)."""
    several = [(v, q, w, o) for v, q, w, o in warmup_pairs() if len(w.seeds) > 1]
    if not several:
        return ""
    ramp = several[0][2].configs[0]["trigger"]["penalty_warmup"]
    lifted = [(v, q, w, o) for v, q, w, o in several if warmup_change(w, o) == "above"]
    cost = [(v, q, w, o) for v, q, w, o in several if warmup_change(w, o) == "below"]
    text = (f" The triggered runs ramp the penalty up over the first {100 * ramp:.0f}% of the env steps "
            f"(a learned trigger's default). Against their twins without the ramp (sweep `{WARMUP}`, the "
            f"same seeds) it is above at {len(lifted)} of {len(several)} points")
    if lifted:
        text += " (" + "; ".join(f"{label(v)} at `{q}` {w.r} against {o.r}" for v, q, w, o in lifted) + ")"
    text += f", below at {len(cost)}"
    if cost:
        text += " (" + "; ".join(f"{label(v)} at `{q}` {w.r} against {o.r}" for v, q, w, o in cost) + ")"
    return text + ", level at the others."


def without_keys(config, section, keys):
    """`config` without `keys` in `section`."""
    return without(config, section, lambda k, x: k in keys)


def reference_tried_text():
    """AET-IPPO's penalties on simple_reference, each figure from the records."""
    ippo = Point("simple_reference/ippo/default")
    et = Point("simple_reference/et_ippo/default")
    points = sorted((Point(f"simple_reference/aet_ippo/{d.name}")
                     for d in (RESULTS / "simple_reference" / "aet_ippo").iterdir() if d.is_dir()),
                    key=lambda a: a.rate)
    parts = []
    for a in points:
        penalty = a.configs[0]["trigger"]["penalty"]
        gap = -gap_pct(a.ret, Point(ippo.path, a.seeds).ret)
        where = f"{abs(gap):.1f}% {'below' if gap > 0 else 'above'} IPPO"
        part = f"penalty {penalty:g} decides at rate {a.rt} and lands {where} on {len(a.seeds)} seeds"
        if len(a.seeds) > 3:
            first = [s for s in a.seeds if s < 3]
            part += f" ({below(Point(a.path, first).ret, Point(ippo.path, first).ret)}% on seeds 0-2)"
        if a.rate > RATE_CAP:
            part += ", above the rate cap"
        elif gap <= 5:
            part += ", within the 5% target"
        else:
            part += ", short of the 5% target"
        parts.append(part)
    capped = [a for a in points if a.rate <= RATE_CAP]
    best = max(capped, key=lambda a: a.ret) if capped else None
    text = "AET-IPPO's penalties trace its trade-off: " + "; ".join(parts) + "."
    if best:
        ahead = best.ret > et.ret
        text += (f" At the same budget AET-IPPO {'does' if ahead else 'does not do'} better than ET-IPPO "
                 f"here ({best.r} at rate {best.rt} against {et.r} at {et.rt})"
                 + ("." if ahead else ", so the paper's claim that AET matches IPPO as the most "
                    "resource-efficient method holds only in part."))
    return text


# A diagnostic sweep, not alternatives of one method: its own section (holding_section).
HOLDING = "holding"


def holding_section():
    """What a learned trigger costs on simple_spread, split into what its holds cost (the same action
    policy deciding at every step, every_step.json of scripts/results.sh) and what its action policy
    has not learned (against IPPO at the same env steps, and at about as many decisions)."""
    rows = load_runs(HOLDING)
    if not rows:
        return
    records = [(row["variant"], ROOT / row["dir"]) for row in rows]
    also = [d for d in ALSO_REPORTED[HOLDING] if (ROOT / d / "summary.json").exists()]
    records += [(Path(d).parts[2], ROOT / d) for d in also]
    runs = {}
    for variant, record in records:
        summary = json.loads((record / "summary.json").read_text())
        every = record / "every_step.json"
        cfg = tomllib.loads((record / "config.toml").read_text())
        runs.setdefault(variant, {}).setdefault(cfg["train"]["total_env_steps"], []).append(
            (summary, json.loads(every.read_text()) if every.exists() else None, cfg))
    print("## What a learned trigger costs: its holds against its learning (`simple_spread`)")
    print()
    print(f"Sweep file `configs/sweeps/{HOLDING}.toml`; records in `results/{HOLDING}/`. Rebuild with")
    print(f"`scripts/results.sh {HOLDING}`, which trains what is missing and evaluates every ET-IPPO run")
    print("again with every agent deciding at every step (`etmapg eval RUN --every-step`: the same")
    print("checkpoint, seed and episodes, the trigger not consulted), into `every_step.json` beside the")
    print("record. Its runs were trained before the penalty warm-up became a learned trigger's default")
    print("and keep the penalty at its full value from the start.")
    print()
    print("| method | actions | env steps | seeds | decisions per agent | return as trained | trigger rate | return deciding every step |")
    print("|---|---|---|---|---|---|---|---|")
    table = {}
    for variant, budgets in runs.items():
        continuous = variant.startswith("continuous_")
        method = variant.removeprefix("continuous_")
        for steps, seeds in sorted(budgets.items()):
            n_agents = seeds[0][2]["env"]["n_agents"]
            ret = mean_se([s["eval_return_mean"] for s, _, _ in seeds])
            rate = mean_se([s["eval_trigger_rate"] for s, _, _ in seeds])
            decisions = statistics.mean(s["policy_calls"] / n_agents for s, _, _ in seeds)
            everies = [e["eval_return_mean"] for _, e, _ in seeds if e is not None]
            every = mean_se(everies) if len(everies) == len(seeds) else None
            table[(method, continuous, steps)] = (ret, every, decisions, rate)
            every_text = f"{fmt(every[0])} +- {fmt(every[1])}" if every else (
                "as trained" if method == "ippo" else "not evaluated")
            print(f"| {label(method)} | "
                  f"{'continuous' if continuous else 'discrete'} | {steps:,} | {len(seeds)} | "
                  f"{decisions:,.0f} | {fmt(ret[0])} +- {fmt(ret[1])} | {fmt(rate[0])} | {every_text} |")
    print()
    print("Returns: the final evaluation's per-agent return, mean +- standard error over seeds; decisions")
    print("per agent: the training's policy calls over the agents (every agent-step for IPPO).")
    for d in dict.fromkeys(str(Path(d).parent) for d in also):
        print(f"The row of `{d}` is the `{Path(d).parts[1]}` sweep's: the same config, the same seeds.")
    print()
    # Per ET-IPPO row: IPPO at the same env steps, and IPPO at the budget whose decisions per
    # agent are nearest ET-IPPO's (a smaller one).
    rows = []
    for (method, continuous, steps), (ret, every, decisions, rate) in sorted(table.items()):
        if method != "et_ippo" or every is None:
            continue
        same = table.get(("ippo", continuous, steps))
        near = min(((k[2], v) for k, v in table.items()
                    if k[0] == "ippo" and k[1] == continuous and k[2] < steps),
                   key=lambda kv: abs(kv[1][2] - decisions), default=None)
        rows.append((continuous, steps, ret[0], every[0], decisions, rate[0], same, near))
    for continuous, steps, ret, every, decisions, rate, same, near in rows:
        text = (f"With {'continuous' if continuous else 'discrete'} actions at {steps / 1e6:g}M env "
                f"steps ET-IPPO returns {fmt(ret)} deciding at {fmt(rate)} of the agent-steps; its "
                f"action policy deciding at every step returns {fmt(every)}, so its holds cost "
                f"{fmt(every - ret)}")
        if same:
            text += (f", while IPPO at the same env steps returns {fmt(same[0][0])}, "
                     f"{fmt(same[0][0] - every)} above the action policy ET-IPPO learned")
        if near:
            near_steps, few = near
            text += (f"; IPPO at {near_steps / 1e6:g}M env steps ({few[2]:,.0f} decisions per agent, "
                     f"against ET-IPPO's {decisions:,.0f}) returns {fmt(few[0][0])}")
        print(textwrap.fill(text + ".", width=100, break_on_hyphens=False))
        print()
    holds = [every - ret for _, _, ret, every, *_ in rows]
    shares = [(every - ret) / (same[0][0] - ret) for _, _, ret, every, _, _, same, _ in rows
              if same and same[0][0] > ret]
    fractions = [decisions / steps for _, steps, _, _, decisions, *_ in rows]
    ahead = all(near and every >= near[1][0][0] for _, _, _, every, _, _, _, near in rows)
    text = (f"What it shows: the holds cost {fmt(min(holds))} to {fmt(max(holds))} of return, "
            f"{100 * min(shares):.0f}% to {100 * max(shares):.0f}% of the gap to IPPO at the same env "
            "steps; the rest is what ET-IPPO's action policy has not yet learned. It learns only from "
            "its own decisions (a held step is the trigger's sample, not the action head's: "
            f"docs/ALGORITHM.md section 3), {min(fractions):.2f} to {max(fractions):.2f} of IPPO's "
            "samples per env step here")
    text += ("; after about as many decisions as IPPO it is at least as good as IPPO's policy (deciding "
             "at every step, it returns at least what IPPO returns at the budget nearest its decisions, "
             "in every row)" if ahead else "")
    text += (". A learned trigger saves policy calls at a cost in env steps, not in what a decision "
             "is worth.")
    print(textwrap.fill(text, width=100, break_on_hyphens=False))
    print()


LONG = "long_budget"
# The long_budget sweep's variants and their points of the simple_spread sweep at 10M env steps.
LONG_TWINS = {"ippo": "simple_spread/ippo/lr=0.002", "et_ippo": "simple_spread/et_ippo/lr=0.002_penalty=0.08"}


def budget_free(config):
    """A config without its budget, and without the trigger's keys when it has no trigger to read
    them (`mode = "always"`: the [trigger] table but its mode, the trigger head's keys elsewhere), so
    that an always-deciding run compares equal to one trained when those defaults were others."""
    config = without_keys(config, "train", ("total_env_steps",))
    if config["trigger"]["mode"] != "always":
        return config
    config = {table: ({k: v for k, v in keys.items() if "trigger" not in k}
                      if isinstance(keys, dict) else keys) for table, keys in config.items()}
    config["trigger"] = {"mode": "always"}
    return config


def long_budget_points():
    """{variant: [(env steps, Point)]} from the simple_spread sweep's compared points and the
    long_budget sweep's runs of the same configs at a larger budget, on the long runs' seeds; {}
    without records. Fails unless each long run is its twin with another budget alone."""
    found = {}
    for variant, twin in LONG_TWINS.items():
        if not has_records(f"{LONG}/{variant}/default"):
            continue
        long = Point(f"{LONG}/{variant}/default")
        short = Point(twin, long.seeds)
        if short.seeds != long.seeds or any(budget_free(a) != budget_free(b)
                                            for a, b in zip(short.configs, long.configs)):
            raise SystemExit(f"results_report: results/{long.path} is not results/{twin} "
                             "with another budget")
        steps = lambda p: p.configs[0]["train"]["total_env_steps"]
        found[variant] = sorted(((steps(p), p) for p in (short, long)), key=lambda sp: sp[0])
    return found if len(found) == len(LONG_TWINS) else {}


def long_budget_brief():
    """ET-IPPO's gap to IPPO at the long_budget sweep's budget against the paper-task budget, a
    sentence for the README ("" without the records)."""
    found = long_budget_points()
    if not found:
        return ""
    (short, ippo_s), (long, ippo_l) = found["ippo"]
    (_, et_s), (_, et_l) = found["et_ippo"]
    text = (f" At {long / 1e6:g}M env steps (sweep `{LONG}`, {len(et_l.seeds)} seeds) ET-IPPO returns "
            f"{et_l.r_se} at {et_l.pct}, {below(et_l.ret, ippo_l.ret)}% below IPPO's {ippo_l.r_se}, "
            f"against {below(et_s.ret, ippo_s.ret)}% at {short / 1e6:g}M on the same seeds")
    policy = et_l.every_step()
    if policy:
        text += (f"; its action policy deciding at every step returns {fmt(policy.ret)}, "
                 f"{level(policy, ippo_s, f'IPPO at {short / 1e6:g}M')} ({ippo_s.r}) after "
                 f"{et_l.decisions / 1e6:.1f}M decisions per agent against IPPO's "
                 f"{ippo_s.decisions / 1e6:.1f}M")
    return text + "."


def long_budget_section():
    """ET-IPPO's gap to IPPO on simple_spread at the paper-task budget and at a larger one."""
    found = long_budget_points()
    if not found:
        return
    ippo, et = dict(found["ippo"]), dict(found["et_ippo"])
    budgets = sorted(ippo)
    print(f"## Beyond the paper's budget: ET-IPPO against IPPO at "
          f"{' and '.join(f'{b / 1e6:g}M' for b in budgets)} env steps (`simple_spread`)")
    print()
    print(fill(f"""Sweep file `configs/sweeps/{LONG}.toml`; records in `results/{LONG}/`. Rebuild with
`scripts/results.sh {LONG}`, which also evaluates each ET-IPPO run deciding at every step
(`every_step.json`, as in the holding section). IPPO and ET-IPPO at the configs of the
`simple_spread` sweep's compared points (ET-IPPO with the penalty warm-up, a learned trigger's
default), at a larger budget; the rows at {budgets[0] / 1e6:g}M env steps are the `simple_spread`
sweep's runs on the same seeds. The learning rate anneals to 0 over each run's own budget."""))
    print()
    print("| env steps | seeds | IPPO | ET-IPPO | trigger rate | decisions per agent | gap | ET-IPPO deciding every step |")
    print("|---|---|---|---|---|---|---|---|")
    for steps in budgets:
        a, b = ippo[steps], et[steps]
        policy = b.every_step()
        every_text = fmt(policy.ret) if policy else "not evaluated"
        print(f"| {steps:,} | {len(b.seeds)} | {a.r_se} | {b.r_se} | {b.rt} | {b.decisions:,.0f} | "
              f"{fmt(gap_pct(b.ret, a.ret), 1)}% | {every_text} |")
    print()
    print("Returns: the final evaluation's per-agent return, mean +- standard error over seeds; gap: ET-IPPO")
    print("against IPPO at the same budget, in percent of IPPO's return.")
    print()
    short, long = budgets[0], budgets[-1]
    gaps = [gap_pct(et[s].ret, ippo[s].ret) for s in (short, long)]
    text = (f"At {short / 1e6:g}M env steps ET-IPPO ends {fmt(-gaps[0], 1)}% below IPPO, at "
            f"{long / 1e6:g}M {fmt(-gaps[1], 1)}% ({'within' if gaps[1] >= -5 else 'outside'} the "
            f"paper-task target's 5%). From {short / 1e6:g}M to {long / 1e6:g}M IPPO moves "
            f"{signed(ippo[long].ret - ippo[short].ret)} and ET-IPPO {signed(et[long].ret - et[short].ret)}; "
            f"ET-IPPO at {long / 1e6:g}M is {level(et[long], ippo[short], f'IPPO at {short / 1e6:g}M')} "
            f"({et[long].r_se} against {ippo[short].r_se}).")
    policy = et[long].every_step()
    if policy:
        whole = policy.ret
        text += (f" Deciding at every step, ET-IPPO's {long / 1e6:g}M action policy returns {fmt(whole)}: "
                 f"its holds cost {fmt(whole - et[long].ret)} of the {fmt(ippo[long].ret - et[long].ret)} "
                 "it is behind IPPO at that budget, and the action policy "
                 f"{'itself is behind IPPO by the rest' if whole < ippo[long].ret else 'is at least as good as IPPO'}.")
        # The action policy against IPPO's after about as many decisions.
        mine, theirs = et[long].decisions, ippo[short].decisions
        verdict = level(policy, ippo[short], f"IPPO at {short / 1e6:g}M")
        text += (f" That action policy made {mine / 1e6:.1f}M decisions per agent in training "
                 f"({100 * abs(1 - mine / theirs):.0f}% {'fewer' if mine < theirs else 'more'} than IPPO at "
                 f"{short / 1e6:g}M); deciding at every step it is {verdict} ({fmt(whole)} +- "
                 f"{fmt(policy.se)} against {ippo[short].r_se})")
        text += ("; here, unlike the holding section's rows, the count of decisions alone does not "
                 "explain what the action policy lacks." if verdict.startswith("below") else ".")
    print(fill(text))
    print()


EVERY_STEP = "every_step"


def every_step_section():
    """ET-IPPO and AET-IPPO with a share of their training instances deciding at every step,
    against the same configs without them (for ET-IPPO the holding sweep's, at the same env
    steps) and IPPO."""
    rows = load_runs(EVERY_STEP)
    if not rows:
        return
    records = [ROOT / row["dir"] for row in rows]
    records += [d for d in (ROOT / p for p in ALSO_REPORTED[EVERY_STEP]) if (d / "summary.json").exists()]
    methods = {"always": "IPPO", "learned": "ET-IPPO", "attention": "AET-IPPO"}
    runs = {}
    every_step = {}
    for record in records:
        summary = json.loads((record / "summary.json").read_text())
        cfg = tomllib.loads((record / "config.toml").read_text())
        mode = cfg["trigger"]["mode"]
        share = cfg["trigger"].get("every_step_share", 0.0) if mode != "always" else None
        key = (mode, share, cfg["train"]["total_env_steps"])
        runs.setdefault(key, []).append((summary, cfg))
        # The holding sweep's evaluation of the same checkpoint deciding at every step.
        if (record / "every_step.json").exists():
            every_step.setdefault(key, []).append(
                json.loads((record / "every_step.json").read_text())["eval_return_mean"])
    print("## Beyond the paper: training the action head on more decisions (`simple_spread`)")
    print()
    print(f"Sweep file `configs/sweeps/{EVERY_STEP}.toml`; records in `results/{EVERY_STEP}/`. Rebuild with")
    print(f"`scripts/results.sh {EVERY_STEP}`. A learned trigger's action head learns from its events alone (the")
    print("section above); `trigger.every_step_share` lets a share of each actor's training instances decide at")
    print("every step, as forced events, so that the action head gets more samples per env step while the")
    print("trigger learns from the other instances (docs/ALGORITHM.md section 3). The evaluations run the")
    print("learned trigger in every instance.")
    print()
    print("| method | instances deciding every step | env steps | seeds | decisions per agent in training | return | trigger rate |")
    print("|---|---|---|---|---|---|---|")
    table = {}
    order = list(methods)
    for (mode, share, steps), seeds in sorted(
            runs.items(), key=lambda kv: (order.index(kv[0][0]), kv[0][1] or 0, kv[0][2])):
        n_agents = seeds[0][1]["env"]["n_agents"]
        ret = mean_se([s["eval_return_mean"] for s, _ in seeds])
        rate = mean_se([s["eval_trigger_rate"] for s, _ in seeds])
        decisions = statistics.mean(s["policy_calls"] / n_agents for s, _ in seeds)
        table[(mode, share, steps)] = (ret, rate, decisions, len(seeds))
        shown = "all" if share is None else f"{share:g}"
        print(f"| {methods[mode]} | {shown} | {steps:,} | {len(seeds)} | {decisions:,.0f} | "
              f"{fmt(ret[0])} +- {fmt(ret[1])} | {fmt(rate[0])} |")
    print()
    print("Returns: the final evaluation's per-agent return, mean +- standard error over seeds. ET-IPPO's")
    print(f"rows without a share of instances are the `{HOLDING}` sweep's (the same configs, the same seeds).")
    print()
    for (mode, share, steps), (ret, rate, decisions, seeds) in sorted(
            ((k, v) for k, v in table.items() if k[1]), key=lambda kv: (order.index(kv[0][0]), kv[0][1:])):
        base = table.get((mode, 0.0, steps))
        if base is None:
            continue
        diff = ret[0] - base[0][0]
        se = math.hypot(ret[1], base[0][1])
        verdict = (f"one seed against {base[3]}, so no standard error of the difference" if seeds < 2
                   else "beyond two standard errors" if apart(ret, base[0])
                   else "within two standard errors")
        verdict += "" if seeds < 2 else f" ({fmt(se)})"
        own_seeds = {s["seed"] for s, _ in runs[(mode, share, steps)]}
        same_seeds = [s["eval_return_mean"] for s, _ in runs[(mode, 0.0, steps)] if s["seed"] in own_seeds]
        if len(same_seeds) < base[3]:
            verdict += (f"; on the same seed{'s' if len(same_seeds) > 1 else ''} without the share "
                        f"{fmt(statistics.mean(same_seeds))}")
        text = (f"At {steps / 1e6:g}M env steps with {share:g} of the instances deciding at every step, "
                f"{methods[mode]}'s agents make {decisions / base[2]:.2f} times the decisions in training and "
                f"return {fmt(ret[0])} at a trigger rate of {fmt(rate[0])}, against {fmt(base[0][0])} at "
                f"{fmt(base[1][0])} without: {'+' if diff >= 0 else ''}{fmt(diff)}, {verdict}.")
        everies = every_step.get((mode, 0.0, steps), [])
        if len(everies) == base[3] and ret[0] > statistics.mean(everies):
            text += (" The trigger rate is higher too, which does not explain it: the run without the "
                     f"share returns {fmt(statistics.mean(everies))} with its agents deciding at every "
                     "step (the holding sweep's `--every-step` evaluation), less than this one returns "
                     f"deciding at {fmt(rate[0])} of the steps.")
        elif len(everies) == base[3]:
            text += (f" Deciding at every step, the run without the share returns "
                     f"{fmt(statistics.mean(everies))} (the holding sweep's `--every-step` evaluation).")
        print(textwrap.fill(text, width=100, break_on_hyphens=False))
        print()


HIDDEN = "hidden_others"
# The hidden_others sweep's methods with the positions observed: the same configs, seeds and
# budget, from the sweeps that trained them (AET-IPPO's at a share of 0, its default).
SEEN = {"ippo": f"{HOLDING}/ippo/total_env_steps=3000000",
        "et_ippo": f"{HOLDING}/et_ippo/total_env_steps=3000000",
        "aet_ippo": f"{EVERY_STEP}/aet_ippo/every_step_share=0"}


# The hidden_others variant that trains ET-IPPO at its other penalties with the positions observed.
OBSERVED = "et_ippo_observed"


def has_records(path):
    return any((d / "summary.json").exists() for d in (RESULTS / path).glob("seed*"))


def hidden_points():
    """Each method's (hidden, seen) Points at its config's penalty over the hidden runs' seeds, and
    the hidden runs at other penalties (the sweep's `penalty=` points) by method; None until every
    method has records. Fails unless each hidden record hides the positions and its seen record
    has the same seed and config with them observed."""
    if not all(has_records(f"{HIDDEN}/{variant}/default") for variant in SEEN):
        return None
    points, others = {}, {}
    for variant, path in SEEN.items():
        hidden = Point(f"{HIDDEN}/{variant}/default")
        seen = Point(path, hidden.seeds)
        if seen.seeds != hidden.seeds:
            raise SystemExit(f"results_report: results/{path} lacks seeds of results/{hidden.path}")
        if not observed_twins(hidden, seen):
            raise SystemExit(f"results_report: results/{path} is not results/{hidden.path} "
                             "with the positions observed")
        points[variant] = (hidden, seen)
        others[variant] = setting_points(variant, "penalty")
    # ET-IPPO at the other penalties with the positions observed, beside its hidden runs there.
    others[OBSERVED] = setting_points(OBSERVED, "penalty")
    hidden_at = {penalty_of(a): a for a in others["et_ippo"]}
    for seen in others[OBSERVED]:
        hidden = hidden_at.get(penalty_of(seen))
        if hidden is None or seen.seeds != hidden.seeds or not observed_twins(hidden, seen):
            raise SystemExit(f"results_report: results/{seen.path} is not a hidden ET-IPPO point "
                             "with the positions observed")
    return points, others


def without(config, section, drop):
    """`config` without the keys of `section` for which `drop(key, value)` holds."""
    return {**config, section: {k: x for k, x in config[section].items() if not drop(k, x)}}


def observed_twins(hidden, seen):
    """Whether each of `seen`'s configs is its seed's `hidden` config with the positions observed
    (a `trigger.every_step_share = 0` written in `seen`, the default, is not a difference). Fails
    if a hidden record observes the others."""
    for h, v in zip(hidden.configs, seen.configs):
        if h["env"].get("observe_others") is not False:
            raise SystemExit(f"results_report: results/{hidden.path} observes the others")
        h = without(h, "env", lambda k, x: k == "observe_others")
        v = without(v, "trigger", lambda k, x: k == "every_step_share" and x == 0)
        if h != v:
            return False
    return True


def setting_points(variant, key):
    """The hidden_others sweep's `key=` points of a variant that have records."""
    return [Point(f"{HIDDEN}/{variant}/{d.name}")
            for d in sorted((RESULTS / HIDDEN / variant).glob(f"{key}=*"))
            if d.name.count("=") == 1 and has_records(f"{HIDDEN}/{variant}/{d.name}")]


# The hidden runs that change one more setting than the positions, by the sweep's point key: the
# key's section in the config, what the table calls it, and the records with the positions
# observed that each method's point is compared with where the sweep does not train that point
# itself as `<method>_observed` (the same config, seeds and budget).
HIDDEN_SETTINGS = {
    "total_env_steps": ("train", "env steps", {
        "et_ippo": f"{WARMUP}/et_ippo/lr=0.002_penalty=0.08",
        "aet_ippo": f"{WARMUP}/aet_ippo/lr=0.002_penalty=0.08"}),
    "trigger_ent_coef": ("algo", "trigger entropy bonus", {}),
    "penalty_warmup": ("trigger", "penalty warm-up", {}),
    "fire_floor": ("trigger", "firing floor", {}),
    "every_step_share": ("trigger", "share deciding every step", {}),
}

# The remedies for a trigger that drops its decisions early (HIDDEN_SETTINGS keys), in the order
# the prose takes them.
REMEDIES = ("penalty_warmup", "every_step_share", "fire_floor")


def hiding(hidden, seen):
    """What hiding the positions does to a return, as the prose prints it."""
    change = hidden.ret - seen.ret
    return f"hiding {'costs' if change < 0 else 'gains'} {fmt(abs(change))}"


def setting_label(key, value):
    """A HIDDEN_SETTINGS value as the prose prints it."""
    name = HIDDEN_SETTINGS[key][1]
    return f"{value / 1e6:g}M {name}" if key == "total_env_steps" else f"{name} {value:g}"


def hidden_settings(points):
    """For each key of HIDDEN_SETTINGS, {method: (hidden point, its observed twin or None)} over
    the methods with records there. Fails unless each point's configs are the method's hidden
    configs at its config's penalty with that one setting changed, seed for seed."""
    found = {}
    for key, (section, _, observed) in HIDDEN_SETTINGS.items():
        for variant, (base, _) in points.items():
            for a in setting_points(variant, key):
                other = lambda k, x: k == key
                if a.seeds != base.seeds or any(
                        without(c, section, other) != without(b, section, other)
                        or c[section].get(key) == b[section].get(key)
                        for c, b in zip(a.configs, base.configs)):
                    raise SystemExit(f"results_report: results/{a.path} is not results/{base.path} "
                                     f"with another {section}.{key}")
                # The same point trained with the positions observed by the sweep itself (variant
                # `<method>_observed`), or else the named record.
                own = [b for b in setting_points(f"{variant}_observed", key)
                       if b.path.rsplit("/", 1)[1] == a.path.rsplit("/", 1)[1]]
                seen = own[0] if own else Point(observed[variant], a.seeds) if variant in observed else None
                if seen is not None:
                    if seen.seeds != a.seeds or not observed_twins(a, seen):
                        raise SystemExit(f"results_report: results/{seen.path} is not "
                                         f"results/{a.path} with the positions observed")
                found.setdefault(key, {})[variant] = (a, seen)
    return found


def hidden_others_section():
    """IPPO, ET-IPPO and AET-IPPO with the other agents' positions hidden, against the same runs
    with them observed: does AET's communication pay where it carries what is not observed?"""
    found = hidden_points()
    if found is None:
        return
    points, others = found
    hidden, seen = points["aet_ippo"]
    steps = hidden.configs[0]["train"]["total_env_steps"]
    sources = ", ".join(f"{label(v)}'s `{path}`" for v, path in SEEN.items())
    print("## Beyond the paper: AET where the messages carry what the observation lacks (`simple_spread`)")
    print()
    print(fill(f"""Sweep file `configs/sweeps/{HIDDEN}.toml`; records in `results/{HIDDEN}/`. Rebuild with
`scripts/results.sh {HIDDEN}`. In `simple_spread` every agent observes the others' positions,
most of what a message would tell it (in `simple_reference` the task's own speech carries what the
hearer lacks), so AET's attention has little to add. With `env.observe_others = false` an agent's
observation holds zeros where the other agents' positions were (README, Environments): only AET's
messages, each agent's encoded observation at its last event, say where the others are.
{steps / 1e6:g}M env steps, seeds {', '.join(map(str, hidden.seeds))}, the same update for every method;
the rows with the positions observed are the records under `results/` of {sources}: the same
configs, seeds and budget."""))
    print()
    settings = hidden_settings(points)
    print("| method | penalty | others' positions | also changed | return | trigger rate | messages per agent-step | critic EV |")
    print("|---|---|---|---|---|---|---|---|")
    rows = [(v, which, "-", a) for v, pair in points.items() for which, a in zip(("hidden", "observed"), pair)]
    rows += [(v, "hidden", "-", a) for v, alternatives in others.items() if v != OBSERVED for a in alternatives]
    rows += [("et_ippo", "observed", "-", a) for a in others[OBSERVED]]
    for key, by_method in settings.items():
        section, name, _ = HIDDEN_SETTINGS[key]
        for variant, pair in by_method.items():
            changed = setting_label(key, pair[0].configs[0][section][key])
            rows += [(variant, which, changed, a)
                     for which, a in zip(("hidden", "observed"), pair) if a is not None]
    for variant, (a, _) in warm_long(settings).items():
        rows.append((variant, "hidden", warm_label(a), a))
    for variant, which, changed, a in rows:
        penalty = "-" if variant == "ippo" else f"{penalty_of(a):g}"
        print(f"| {label(variant)} | {penalty} | {which} | {changed} | {a.r_se} | {a.rt} | {a.msgs} | "
              f"{fmt(a.mean('explained_variance_last10'), 2)} |")
    print()
    print("Returns: the final evaluation's per-agent return, mean +- standard error over seeds.")
    print()
    bonus, budget = hidden_settings_text(points, settings)
    for heading, text in ((f"At {steps / 1e6:g}M env steps", hidden_text(points, others)),
                          ("The trigger's entropy bonus", bonus),
                          ("A longer budget", budget),
                          ("Without the messages", heard_none_text(points, others, settings)),
                          ("What the agents do", behaviour_text(points, others)),
                          ("Where the triggered runs fall short, and a warm-up of the penalty",
                           shortfall_text(points, others, settings))):
        if text:
            print(f"### {heading}")
            print()
            for paragraph in text.split("\n\n"):
                print(textwrap.fill(paragraph, width=100, break_on_hyphens=False))
                print()


def behaviour_text(points, others):
    """What the agents of the hidden section do, in words (RESULTS only): the final evaluations'
    motion (summary.json's `eval_motion`, over every evaluation episode) of every point that has
    one; nothing unless each method's hidden and observed points have it."""
    runs = {(v, which): a for v, pair in points.items() for which, a in zip(("hidden", "observed"), pair)}
    runs.update({(v, f"penalty {penalty_of(a):g}"): a for v in ("et_ippo", "aet_ippo") for a in others[v]})
    runs = {k: a for k, a in runs.items() if a.motions is not None}
    if not all((v, w) in runs for v in points for w in ("hidden", "observed")):
        return ""
    episodes = {s["eval_episodes"] for a in runs.values() for s in a.summaries}
    steps = {c["env"]["max_cycles"] for a in runs.values() for c in a.configs}
    if len(episodes) != 1 or len(steps) != 1:
        raise SystemExit("results_report: the hidden section's motions differ in what they measure")
    pct = lambda x: f"{100 * x:.1f}%"
    of = lambda k, field: [m[field] for m in runs[k].motions]
    mean = lambda k, field: statistics.mean(of(k, field))
    text = (f"From each run's final evaluation (all {episodes.pop()} episodes, summary.json's "
            "`eval_motion`; means over seeds): the share of the agents' steps that apply no movement "
            "(the no-op, held or chosen) is " + "; ".join(
                f"{label(v)} {pct(mean((v, 'hidden'), 'no_move_share'))} with the positions hidden and "
                f"{pct(mean((v, 'observed'), 'no_move_share'))} observed" for v in points)
            + f"; the median step of an agent's last move (of {steps.pop()}) " + "; ".join(
                f"{label(v)} {fmt(mean((v, 'hidden'), 'last_move_median'), 1)} hidden, "
                f"{fmt(mean((v, 'observed'), 'last_move_median'), 1)} observed" for v in points)
            + ". ")
    triggered = [(v, w) for v in ("et_ippo", "aet_ippo") for w in ("hidden", "observed")]
    noop = lambda k: mean(k, "no_move_share")
    last = lambda k: mean(k, "last_move_median")
    if all(noop(k) > 2 * noop(("ippo", k[1])) and last(k) < last(("ippo", k[1])) / 2 for k in triggered):
        text += ("An event-triggered agent makes its moves early and then holds the no-op, coasting to "
                 "a stop under the damping (a held move keeps pushing it on), where IPPO's agents, "
                 "deciding at every step, keep correcting to the end. ")
    idle = lambda k, where: (f"{pct(mean(k, 'still_share'))} {where}" + ("" if not any(of(k, "still_share")) else
                             " (seeds " + ", ".join(pct(x) for x in of(k, "still_share")) + ")"))
    penalty = penalty_of(points["et_ippo"][0])
    lows = lambda v: [q for q in runs if q[0] == v and q[1].startswith("penalty")]
    text += (f"The share of agent-episodes in which the agent never leaves its start (stays within "
             f"{within_of(runs):g} of it before every step, `still_share`: README, summary.json): " + "; ".join(
                 f"{label(v)} " + ", ".join(
                     [idle((v, "hidden"), "with the positions hidden"
                           + ("" if v == "ippo" else f" at penalty {penalty:g}"))]
                     + [idle(q, f"at {q[1].removeprefix('penalty ')}") for q in lows(v)]
                     + [idle((v, "observed"), "observed")]) for v in points) + ". ")
    still, asleep, traced = sleepers([a for k, a in runs.items() if k[0] != "ippo" and k[1] != "observed"],
                             within_of(runs))
    if still:
        text += (f"Of the {still} such agent-episodes of the triggered runs with the positions hidden in "
                 "the traced episodes "
                 f"(eval_trace.json, the first {traced} of each evaluation), {asleep} made one decision, "
                 "the forced one at the first step, chose the no-op and never decided again")
        if asleep == still:
            text += (": an agent at rest with the others hidden observes the same thing at every "
                     "step unless a collision pushes it, so its trigger sees no error and the no-op "
                     "held, only the age since its "
                     "event growing: the inputs of an agent that has reached its landmark and stopped, "
                     "but for the landmarks' offsets")
        text += "."
    return text.rstrip()


def scored(point, psi):
    """`point`'s evaluation return less `psi` for each event its trigger chose, per seed: the
    objective a run at penalty `psi` maximises, for a run trained at any penalty (its chosen events
    per agent-episode are its return less its penalised return, over its own penalty)."""
    own = penalty_of(point)
    return [s["eval_return_mean"] - psi * (s["eval_return_mean"] - s["eval_penalised_return_mean"]) / own
            for s in point.summaries]


def scored_text(point, psi):
    """`scored` as the prose prints it: the mean over seeds and its standard error."""
    mean, se = mean_se(scored(point, psi))
    return f"{fmt(mean)} +- {fmt(se)}"


def early(point, key, fraction):
    """The mean over `point`'s seeds of `key` in the metrics.csv row nearest `fraction` of the
    run's env steps (0: the first update)."""
    values = []
    for rows, config in zip(point.metrics(), point.configs):
        target = fraction * config["train"]["total_env_steps"]
        values.append(float(min(rows, key=lambda r: abs(float(r["env_steps"]) - target))[key]))
    return statistics.mean(values)


def lower_penalty(points, others):
    """The lowest penalty below the hidden section's at which ET-IPPO, AET-IPPO and ET-IPPO with
    the positions observed all have records, with those Points by kind ("et_ippo", "aet_ippo",
    "observed"); (None, {}) without."""
    psi = penalty_of(points["et_ippo"][0])
    low = {v: {penalty_of(a): a for a in others[v]} for v in ("et_ippo", "aet_ippo", OBSERVED)}
    lows = sorted(q for q in set(low["et_ippo"]) & set(low["aet_ippo"]) & set(low[OBSERVED]) if q < psi)
    if not lows:
        return None, {}
    q = lows[0]
    return q, {"et_ippo": low["et_ippo"][q], "aet_ippo": low["aet_ippo"][q], "observed": low[OBSERVED][q]}


def short_of_objective(points, others):
    """Whether the hidden section's runs at its penalty score measurably less under that penalty
    than the runs trained at the lower one ([`lower_penalty`]) score under it, for ET-IPPO and
    AET-IPPO with the positions hidden and ET-IPPO observed: {kind: (run, lower run, measurably
    less, every seed less)}; {} without the lower runs."""
    q, lower = lower_penalty(points, others)
    if q is None:
        return {}
    psi = penalty_of(points["et_ippo"][0])
    runs = {"et_ippo": points["et_ippo"][0], "aet_ippo": points["aet_ippo"][0],
            "observed": points["et_ippo"][1]}
    found = {}
    for kind, a in runs.items():
        b = lower[kind]
        (ma, sa), (mb, sb) = mean_se(scored(a, psi)), mean_se(scored(b, psi))
        found[kind] = (a, b, mb > ma and apart((ma, sa), (mb, sb)), min(scored(b, psi)) > max(scored(a, psi)))
    return found


def paired_change(a, reports):
    """The mean over seeds of an evaluation's return less the seed's own final evaluation (the
    same checkpoint, seed and episodes, so the difference pairs them), and its standard error."""
    return mean_se([r["eval_return_mean"] - s["eval_return_mean"] for r, s in zip(reports, a.summaries)])


def signed(x):
    return f"{'+' if x >= 0 else ''}{fmt(x)}"


def shortfall_text(points, others, settings):
    """Where the hidden section's triggered runs end below their own objective, and what the runs
    that let the action head learn before the trigger drops its decisions give at the same budget
    (RESULTS only; "" without the records at the lower penalty and the warm-up)."""
    (ippo, _), (et, _) = points["ippo"], points["et_ippo"]
    psi = penalty_of(et)
    q, lower = lower_penalty(points, others)
    warm = settings.get("penalty_warmup", {})
    if q is None or not all(v in warm for v in ("et_ippo", "aet_ippo")):
        return ""
    short = short_of_objective(points, others)
    names = {"et_ippo": "ET-IPPO", "aet_ippo": "AET-IPPO", "observed": "ET-IPPO with the positions observed"}
    text = (f"Scored with the penalty they train under ({psi:g} for each event the trigger chose: "
            "summary.json's `eval_penalised_return_mean`), against the runs trained at "
            f"{q:g} scored under the same {psi:g} (their chosen events counted from their own "
            "penalised return): " + "; ".join(
                f"{names[k]} {scored_text(a, psi)} against {scored_text(b, psi)}"
                + (f", every seed at {q:g} above every seed at {psi:g}" if every else
                   ", measurably below" if less else "")
                for k, (a, b, less, every) in short.items()) + ". ")
    if all(less for _, _, less, _ in short.values()):
        text += (f"Training at {psi:g} ends below what its own objective can reach: a policy that "
                 "decides more often earns more under it. ")
    et_q = lower["et_ippo"]
    rate = lambda a, x: early(a, "trigger_rate", x)
    entropy = lambda a, x: early(a, "action_entropy", x)
    text += (f"\n\nHow the runs get there (ET-IPPO with the positions hidden, metrics.csv): the trigger "
             f"rate falls from {fmt(rate(et, 0))} at the first update to {fmt(rate(et, 0.1))} by a tenth "
             f"of the run ({fmt(rate(et_q, 0.1))} at penalty {q:g}), and the entropy of the action "
             f"head's decisions from {fmt(entropy(et, 0), 2)} to {fmt(entropy(et, 0.1), 2)} "
             f"({fmt(entropy(et_q, 0.1), 2)} at {q:g}, IPPO's {fmt(entropy(ippo, 0.1), 2)}). ")
    if rate(et, 0.1) < rate(et_q, 0.1) and entropy(et, 0.1) < min(entropy(et_q, 0.1), entropy(ippo, 0.1)):
        text += ("This is consistent with a trigger that learns to drop decisions in the first tenth "
                 "of the run, when the action head has had few updates and a new decision may be worth "
                 "little more than the held action, so that the penalty is much of what firing "
                 "changes; the action head commits sooner than at the lower penalty or in IPPO, on "
                 "fewer decisions, and goes on learning from the few that are left. ")
    text += asked_again_text(points)
    # What lets the action head learn first, at the same budget and penalty.
    described = {
        "penalty_warmup": lambda x: (f"the penalty ramped from 0 over the first {100 * x:g}% of the env "
                                     "steps (`trigger.penalty_warmup`)"),
        "every_step_share": lambda x: (f"{100 * x:g}% of the training instances deciding at every step "
                                       "(`trigger.every_step_share`)"),
        "fire_floor": lambda x: f"a firing floor of {x:g} in training and evaluation (`trigger.fire_floor`)",
    }
    parts = []
    for key in REMEDIES:
        section = HIDDEN_SETTINGS[key][0]
        for variant, (a, seen) in settings.get(key, {}).items():
            value = a.configs[0][section][key]
            base = points[variant][0]
            part = (f"{label(variant)} with {described[key](value)} {a.r_se} at rate {a.rt}, in return "
                    f"{level(a, base, 'its run without')} ({base.r}), scored at {psi:g} {scored_text(a, psi)}")
            if a.motions is not None:
                part += f", {a.still_pct} of agent-episodes at rest"
            if seen is not None:
                part += (f"; with the positions observed {seen.r_se} at {seen.rt}, "
                         f"{level(seen, points[variant][1], 'its run without')} ({points[variant][1].r})")
            parts.append(part)
    text += "\n\nAt the same budget and penalty, with the positions hidden: " + "; ".join(parts) + ". "
    closed = []
    for v in ("et_ippo", "aet_ippo"):
        at = lambda a: statistics.mean(scored(a, psi))
        base, low, a = points[v][0], lower[v], warm[v][0]
        gap = at(low) - at(base)
        if gap > 0 and at(a) > at(base):
            closed.append(f"{label(v)} {100 * (at(a) - at(base)) / gap:.0f}% (of {fmt(gap)}), deciding at "
                          f"{a.rt} against {low.rt}")
    if closed:
        text += (f"Of what the runs at {q:g} score under {psi:g} above the runs at {psi:g}, the warm-up "
                 "wins back " + "; ".join(closed) + ". ")
    text += f"With the warm-up AET-IPPO is {versus_et(warm['aet_ippo'][0], warm['et_ippo'][0])}. "
    text += warmup_long_text(points, settings)
    return text.rstrip()


def asked_again_text(points):
    """The hidden section's ET-IPPO and AET-IPPO checkpoints evaluated again with a floor under
    the trigger's firing probability (fire_floor.json) and deciding at every step (every_step.json):
    how many of their agents at rest stay there and what the return does, paired seed by seed ("" 
    without the evaluations)."""
    asked, floors, kept, changes = [], set(), {}, {}
    for variant in ("et_ippo", "aet_ippo"):
        a = points[variant][0]
        floored = a.evaluated("fire_floor.json")
        every = a.evaluated("every_step.json", [], every_step=True)
        if floored is None or every is None or a.motions is None:
            return ""
        if any(len(r["overrides"]) != 1 or not r["overrides"][0].startswith("trigger.fire_floor=")
               for r in floored):
            raise SystemExit(f"results_report: a fire_floor.json of results/{a.path} is not an "
                             "evaluation at another floor alone")
        floors |= {float(r["overrides"][0].removeprefix("trigger.fire_floor=")) for r in floored}
        trained = statistics.mean(m["still_share"] for m in a.motions)
        still = lambda reports: statistics.mean(r["eval_motion"]["still_share"] for r in reports)
        kept[variant] = (still(floored) / trained, still(every) / trained)
        change = lambda reports: paired_change(a, reports)
        changes[variant] = (change(floored), change(every))
        pct = lambda x: f"{100 * x:.1f}%"
        ret = lambda reports: fmt(statistics.mean(r["eval_return_mean"] for r in reports))
        asked.append(f"{label(variant)} decides at rate "
                     f"{fmt(statistics.mean(r['eval_trigger_rate'] for r in floored))}, {pct(still(floored))} "
                     f"of its agent-episodes stay at their start ({a.still_pct} as trained), and it "
                     f"returns {ret(floored)} ({a.r} as trained, a change of {signed(change(floored)[0])} +- "
                     f"{fmt(change(floored)[1])} seed by seed); deciding at every step (`--every-step`, "
                     f"every_step.json) {pct(still(every))} and {ret(every)} ({signed(change(every)[0])} +- "
                     f"{fmt(change(every)[1])})")
    if len(floors) != 1:
        raise SystemExit("results_report: the hidden section's fire_floor.json differ in floor")
    floor = floors.pop()
    text = (f"\n\nThe agents that never leave their start (What the agents do, above), asked to decide "
            f"again: the same checkpoints, seeds and episodes evaluated with the trigger's firing "
            f"probability never under {floor:g} (`etmapg eval --set trigger.fire_floor={floor:g}`, "
            "fire_floor.json beside the records): " + "; ".join(asked) + ". ")
    text += ("Of the share at rest as trained, " + ", ".join(
        f"{label(v)}'s stays at rest {100 * f:.0f}% under the floor and {100 * e:.0f}% deciding at every step"
        for v, (f, e) in kept.items()) + ": asked again, the action head picks a move for some of these "
        "agents and keeps the others where they are. ")
    gains = {v: [apart(c, (0.0, 0.0)) and c[0] > 0 for c in pair] for v, pair in changes.items()}
    flat = [label(v) for v, g in gains.items() if not any(g)]
    up = [label(v) for v, g in gains.items() if all(g)]
    if flat:
        text += (f"More decisions from the same trained policy do not raise {' or '.join(flat)}'s "
                 "return measurably")
        text += f"; {' and '.join(up)}'s rises a little. " if up else ". "
    return text


def warm_long(settings):
    """The hidden section's warm-up runs at the longer budget: {variant: (run, its run there
    without the warm-up)} over ET-IPPO and AET-IPPO where recorded. Fails unless each differs
    from its run without in the warm-up alone, seed for seed."""
    long = settings.get("total_env_steps", {})
    found = {}
    for variant in ("et_ippo", "aet_ippo"):
        if variant not in long:
            continue
        without_warm = long[variant][0]
        value = without_warm.configs[0]["train"]["total_env_steps"]
        for d in sorted((RESULTS / HIDDEN / variant).glob(f"total_env_steps={value}_penalty_warmup=*")):
            a = Point(f"{HIDDEN}/{variant}/{d.name}")
            strip = lambda c: without_keys(c, "trigger", ("penalty_warmup",))
            if a.seeds != without_warm.seeds or any(
                    strip(c) != strip(b) or c["trigger"].get("penalty_warmup", 0) == b["trigger"].get("penalty_warmup", 0)
                    for c, b in zip(a.configs, without_warm.configs)):
                raise SystemExit(f"results_report: results/{a.path} is not results/{without_warm.path} "
                                 "with a penalty warm-up")
            found[variant] = (a, without_warm)
    return found


def warm_label(a):
    """What a warm-up run at the longer budget changes, as the table and the prose print it."""
    return (f"{setting_label('total_env_steps', a.configs[0]['train']['total_env_steps'])}, "
            f"{setting_label('penalty_warmup', a.configs[0]['trigger']['penalty_warmup'])}")


def against_ippo(a, ippo):
    """A triggered run against IPPO at its budget, as the prose prints it: level, or above it by
    how much at what share of IPPO's decisions, or below it."""
    text = f"{level(a, ippo, 'IPPO')} ({ippo.r_se})"
    if above(a, ippo):
        text += (f" by {fmt(a.ret - ippo.ret)} ({errors_apart(a, ippo)} standard errors of the "
                 f"difference) at {a.pct} of its decisions")
    return text


def warmup_long_text(points, settings):
    """The hidden section's warm-up at the longer budget beside the runs there without it ("" 
    without records)."""
    psi = penalty_of(points["et_ippo"][0])
    found = warm_long(settings)
    if not found:
        return ""
    ippo = settings["total_env_steps"].get("ippo", (None,))[0]
    later = []
    for variant, (a, without_warm) in found.items():
        part = (f"{label(variant)} {a.r_se} at rate {a.rt} with the penalty ramped over the "
                f"first {100 * a.configs[0]['trigger']['penalty_warmup']:g}%, in return "
                f"{level(a, without_warm, 'its run without')} ({without_warm.r_se} at "
                f"{without_warm.rt}), scored at {psi:g} {scored_text(a, psi)} against "
                f"{scored_text(without_warm, psi)}")
        if ippo is not None:
            part += f", and {against_ippo(a, ippo)}"
        later.append(part)
    steps = {a.configs[0]["train"]["total_env_steps"] for a, _ in found.values()}
    text = f"\n\nAt {steps.pop() / 1e6:g}M env steps, the positions hidden: " + "; ".join(later) + ". "
    if len(found) == 2:
        text += f"With the warm-up there AET-IPPO is {versus_et(found['aet_ippo'][0], found['et_ippo'][0])}. "
    return text


def versus_et(aet, et):
    """AET-IPPO against ET-IPPO, with the difference where it is measurable."""
    text = level(aet, et, "ET-IPPO")
    if apart((aet.ret, aet.se), (et.ret, et.se)):
        text += (f" by {fmt(abs(aet.ret - et.ret))} ({fmt(abs(aet.ret - et.ret) / math.hypot(aet.se, et.se), 1)} "
                 "standard errors of the difference)")
    return text


def shortfall_brief(points, others, settings):
    """The hidden section's triggered runs against their own objective and the warm-up of the
    penalty, a sentence each (the README's; "" without the records)."""
    warm = settings.get("penalty_warmup", {})
    short = short_of_objective(points, others)
    if not all(v in warm for v in ("et_ippo", "aet_ippo")) or not short:
        return ""
    et, low, less, _ = short["et_ippo"]
    psi, q = penalty_of(et), penalty_of(low)
    (a, _), (b, _) = warm["et_ippo"], warm["aet_ippo"]
    aet = points["aet_ippo"][0]
    share = lambda p: f"{100 * p.configs[0]['trigger']['penalty_warmup']:g}%"
    if share(a) != share(b):
        raise SystemExit("results_report: the hidden ET-IPPO and AET-IPPO differ in warm-up")
    text = (f"Scored under its own penalty {psi:g}, ET-IPPO with the positions hidden "
            f"({scored_text(et, psi)}) is {'measurably below' if less else 'not measurably below'} "
            f"its runs trained at {q:g} ({scored_text(low, psi)}). ")
    if less and early(et, "trigger_rate", 0.1) < early(low, "trigger_rate", 0.1):
        text += (f"Its trigger rate falls to {fmt(early(et, 'trigger_rate', 0.1))} by a tenth of the run "
                 f"({fmt(early(low, 'trigger_rate', 0.1))} at {q:g}). ")
    text += (f"Ramping the penalty up over the first {share(a)} of the env steps "
             f"(`trigger.penalty_warmup`) gives ET-IPPO {a.r_se} at rate {a.rt} "
             f"({level(a, et, 'the run without')}, {et.r}) and AET-IPPO {b.r_se} at {b.rt} "
             f"({level(b, aet, 'the run without')}, {aet.r}). ")
    long = warm_long(settings)
    ippo = settings.get("total_env_steps", {}).get("ippo", (None,))[0]
    if "aet_ippo" in long and ippo is not None:
        c, without_warm = long["aet_ippo"]
        text += (f"At {c.configs[0]['train']['total_env_steps'] / 1e6:g}M env steps, ramped over the "
                 f"first {100 * c.configs[0]['trigger']['penalty_warmup']:g}%, AET-IPPO returns {c.r_se} "
                 f"at rate {c.rt} ({without_warm.r} without), {against_ippo(c, ippo)}. ")
    return text.rstrip()


def within_of(runs):
    """The one `still_within` of the motions of `runs` (a dict of Points)."""
    within = {m["still_within"] for a in runs.values() for m in a.motions}
    if len(within) != 1:
        raise SystemExit("results_report: the motions compared measure stillness differently")
    return within.pop()


def sleepers(points, within):
    """Over the traced episodes of `points`: the agent-episodes that stay within `within` of their
    start at every step, how many of them had one event (the first step's) and applied only the
    no-op, and the episodes traced per seed."""
    still = asleep = 0
    traced = set()
    for a in points:
        for seed in a.seeds:
            trace = json.loads((RESULTS / a.path / f"seed{seed}" / "eval_trace.json").read_text())
            traced.add(len(trace["episodes"]))
            for episode in trace["episodes"]:
                pos = episode["agent_pos"]
                for i in range(trace["n_agents"]):
                    if all(math.dist(pos[0][i], p[i]) < within for p in pos):
                        still += 1
                        asleep += (sum(step[i] for step in episode["event"]) == 1
                                   and episode["event"][0][i] == 1
                                   and all(step[i] == 0 for step in episode["action"]))
    if len(traced) != 1:
        raise SystemExit("results_report: the records compared trace different episode counts")
    return still, asleep, traced.pop()


def heard_none_text(points, others, settings):
    """What AET-IPPO's trained policies lose when no one hears anyone, in words (RESULTS only):
    every AET point of the section whose seeds all have no_messages.json."""
    cases = [("hidden", f"penalty {penalty_of(points['aet_ippo'][0]):g}", points["aet_ippo"][0]),
             ("observed", f"penalty {penalty_of(points['aet_ippo'][1]):g}", points["aet_ippo"][1])]
    cases += [("hidden", f"penalty {penalty_of(a):g}", a) for a in others["aet_ippo"]]
    for key, by_method in settings.items():
        section, name, _ = HIDDEN_SETTINGS[key]
        if "aet_ippo" in by_method:
            hidden, seen = by_method["aet_ippo"]
            changed = setting_label(key, hidden.configs[0][section][key])
            cases += [(which, changed, a) for which, a in (("hidden", hidden), ("observed", seen))
                      if a is not None]
    if "aet_ippo" in warm_long(settings):
        a = warm_long(settings)["aet_ippo"][0]
        cases.append(("hidden", warm_label(a), a))
    parts, losses = [], {"hidden": [], "observed": []}
    for which, what, a in cases:
        deaf = a.heard_none
        if deaf is None:
            continue
        ret, se, rate = deaf
        loss = a.ret - ret
        losses[which].append(apart((a.ret, a.se), (ret, se)) and loss > 0)
        parts.append(f"positions {which}, {what}: {fmt(ret)} +- {fmt(se)} at rate {fmt(rate)} against "
                     f"{a.r_se} at {a.rt} as trained ({'a loss' if loss > 0 else 'a gain'} of {fmt(abs(loss))})")
    if not parts:
        return ""
    text = ("AET-IPPO's trained policies evaluated with no one hearing anyone (the same checkpoints, "
            "seeds and episodes, `etmapg eval --set trigger.comm_graph=none`, each agent attending "
            "over its own latest message alone): " + "; ".join(parts) + ". ")
    if losses["hidden"] and all(losses["hidden"]):
        text += ("Where the positions are hidden every policy loses measurably without the messages: "
                 "the trained policies depend on them (the loss also holds what a board of one entry, "
                 "which training never showed them, does to the attention). ")
    return text.rstrip()


def hidden_brief(points):
    """The hidden runs at the other trigger-entropy bonus and the longer budget, a sentence each
    (the README's)."""
    settings = hidden_settings(points)
    text = ""
    for key, what in (("trigger_ent_coef", "With the trigger's entropy bonus at {value:g}"),
                      ("total_env_steps", "At {millions:g}M env steps")):
        found = settings.get(key, {})
        if "et_ippo" not in found or "aet_ippo" not in found:
            continue
        (et, _), (aet, _) = found["et_ippo"], found["aet_ippo"]
        value = aet.configs[0][HIDDEN_SETTINGS[key][0]][key]
        text += (what.format(value=value, millions=value / 1e6)
                 + f" AET-IPPO returns {aet.r_se} at rate {aet.rt}, {level(aet, et, 'ET-IPPO')} "
                 f"({et.r_se} at {et.rt}). ")
    return text.rstrip()


def hidden_settings_text(points, settings):
    """What the hidden runs with one more setting changed show, in words (RESULTS only): the
    paragraph on the trigger-entropy bonus and the one on the longer budget ("" without records)."""
    text = ""
    ent = settings.get("trigger_ent_coef", {})
    if "et_ippo" in ent and "aet_ippo" in ent:
        parts = []
        for variant in ("et_ippo", "aet_ippo"):
            a, base = ent[variant][0], points[variant][0]
            parts.append(f"{label(variant)} returns {a.r_se} at rate {a.rt} (its trigger's entropy over "
                         f"the second half of the run {fmt(late_mean(a, 'trigger_entropy'), 2)} against "
                         f"{fmt(late_mean(base, 'trigger_entropy'), 2)}; {level(a, base, 'its run at ' + format(base.configs[0]['algo']['trigger_ent_coef'], 'g'))}, "
                         f"at rate {base.rt})")
        coef = ent["et_ippo"][0].configs[0]["algo"]["trigger_ent_coef"]
        text += (f"With the trigger's entropy bonus at {coef:g} (`algo.trigger_ent_coef`, against "
                 f"{points['et_ippo'][0].configs[0]['algo']['trigger_ent_coef']:g} in these configs), the "
                 f"positions hidden and penalty {penalty_of(points['et_ippo'][0]):g}: " + "; ".join(parts) + ". ")
        et_q, aet_q = ent["et_ippo"][0], ent["aet_ippo"][0]
        text += f"At the same bonus AET-IPPO is {level(aet_q, et_q, 'ET-IPPO')}. "
        moved = {v: apart((ent[v][0].ret, ent[v][0].se), (points[v][0].ret, points[v][0].se))
                 for v in ("et_ippo", "aet_ippo")}
        if not any(moved.values()):
            text += ("A trigger kept less certain returns no more: its early certainty is not what "
                     "holds the return. ")
        elif moved["aet_ippo"] and not moved["et_ippo"] and aet_q.ret > points["aet_ippo"][0].ret:
            base = points["aet_ippo"][0]
            spread = math.hypot(aet_q.se, base.se)
            text += (f"The larger bonus leaves ET-IPPO where it was and lifts AET-IPPO by "
                     f"{fmt(aet_q.ret - base.ret)} ({fmt((aet_q.ret - base.ret) / spread, 1)} standard "
                     f"errors of the difference, {len(aet_q.seeds)} seeds): a small gain that ET-IPPO "
                     "does not share. ")
        if ent["et_ippo"][1] is not None and ent["aet_ippo"][1] is not None:
            seen = {v: (ent[v][1], points[v][1]) for v in ("et_ippo", "aet_ippo")}
            text += ("With the positions observed and the same bonus: " + "; ".join(
                f"{label(v)} {a.r_se} at rate {a.rt} ({level(a, b, 'its run at ' + format(b.configs[0]['algo']['trigger_ent_coef'], 'g'))}, "
                f"{b.r_se} at {b.rt})" for v, (a, b) in seen.items())
                + f", AET-IPPO {level(seen['aet_ippo'][0], seen['et_ippo'][0], 'ET-IPPO')}. ")
            if (moved["aet_ippo"] and not apart((seen["aet_ippo"][0].ret, seen["aet_ippo"][0].se),
                                                (seen["aet_ippo"][1].ret, seen["aet_ippo"][1].se))):
                text += "The bonus lifts AET-IPPO only where the positions are hidden. "
    if "et_ippo" in ent and "aet_ippo" in ent:
        pairs = {v: (ent[v][0], points[v][0]) for v in ("et_ippo", "aet_ippo")}
        if all(a.motions is not None and b.motions is not None for a, b in pairs.values()):
            text += ("The share of agent-episodes in which the agent never leaves its start (What the "
                     "agents do, below): " + "; ".join(
                         f"{label(v)} {a.still_pct} at bonus {a.configs[0]['algo']['trigger_ent_coef']:g} against "
                         f"{b.still_pct} at {b.configs[0]['algo']['trigger_ent_coef']:g}" for v, (a, b) in pairs.items())
                     + ". ")
    bonus, text = text.rstrip(), ""
    long = settings.get("total_env_steps", {})
    if all(v in long and long[v][1] is not None for v in points):
        steps = long["et_ippo"][0].configs[0]["train"]["total_env_steps"]
        budget = points["et_ippo"][0].configs[0]["train"]["total_env_steps"]
        text += (f"At {steps / 1e6:g}M env steps (seeds {', '.join(map(str, long['et_ippo'][0].seeds))}), with "
                 "the positions hidden: " + "; ".join(
                     f"{label(v)} {h.r_se}" + ("" if v == "ippo" else f" at rate {h.rt}")
                     + f" ({hiding(h, o)} against {o.r}, observed)" for v, (h, o) in long.items())
                 + ". ")
        (et, _), (aet, _) = long["et_ippo"], long["aet_ippo"]
        gain = {v: long[v][0].ret - points[v][0].ret for v in ("et_ippo", "aet_ippo")}
        text += (f"From {budget / 1e6:g}M to {steps / 1e6:g}M env steps ET-IPPO gains {fmt(gain['et_ippo'])} "
                 f"and AET-IPPO {fmt(gain['aet_ippo'])}, and AET-IPPO is {level(aet, et, 'ET-IPPO')}. ")
        if above(aet, et):
            (_, et_seen), (_, aet_seen) = long["et_ippo"], long["aet_ippo"]
            text += (f"The difference is {fmt(aet.ret - et.ret)}, "
                     f"{errors_apart(aet, et)} standard errors of it, "
                     f"over {len(aet.seeds)} seeds whose AET-IPPO returns spread from "
                     f"{fmt(min(x['eval_return_mean'] for x in aet.summaries))} to "
                     f"{fmt(max(x['eval_return_mean'] for x in aet.summaries))}. With the longer budget "
                     "the messages begin to pay where only they say where the others are, while with the "
                     f"positions observed AET-IPPO stays {level(aet_seen, et_seen, 'ET-IPPO')} "
                     f"({aet_seen.r} against {et_seen.r}). ")
        else:
            text += ("The longer budget does not lift AET-IPPO above ET-IPPO either, at these "
                     "configs' trigger-entropy bonus. ")
    return bonus, text.rstrip()


ANONYMOUS = "hidden_anonymous"


def id_twins(anonymous, named):
    """Whether each of `anonymous`'s configs is its seed's `named` config without agent ids (a
    `trigger.every_step_share = 0` in either, the default, is not a difference). Fails if an
    anonymous record has ids or a named one has none."""
    ids = lambda k, x: k == "agent_id"
    share = lambda k, x: k == "every_step_share" and x == 0
    for a, n in zip(anonymous.configs, named.configs):
        if a["model"]["agent_id"] is not False:
            raise SystemExit(f"results_report: results/{anonymous.path} has agent ids")
        if n["model"]["agent_id"] is not True:
            raise SystemExit(f"results_report: results/{named.path} has no agent ids")
        if (without(without(a, "model", ids), "trigger", share)
                != without(without(n, "model", ids), "trigger", share)):
            return False
    return True


def anonymous_points():
    """Each method's (without ids, with ids) Points with the positions hidden, the hidden_others
    sweep's default points over the same seeds, and the same without ids with the positions
    observed (the sweep's `<method>_observed` variants, None without records) with its twin with
    ids (SEEN); None until every method has records. Fails unless each pair is a config with and
    without ids, or hidden and observed, seed for seed."""
    if not all(has_records(f"{ANONYMOUS}/{v}/default") for v in SEEN):
        return None
    points = {}
    for variant in SEEN:
        anonymous = Point(f"{ANONYMOUS}/{variant}/default")
        named = Point(f"{HIDDEN}/{variant}/default", anonymous.seeds)
        if named.seeds != anonymous.seeds or not id_twins(anonymous, named):
            raise SystemExit(f"results_report: results/{anonymous.path} is not results/{named.path} "
                             "without agent ids")
        seen = None
        if has_records(f"{ANONYMOUS}/{variant}_observed/default"):
            seen = Point(f"{ANONYMOUS}/{variant}_observed/default", anonymous.seeds)
            if seen.seeds != anonymous.seeds or not observed_twins(anonymous, seen):
                raise SystemExit(f"results_report: results/{seen.path} is not results/{anonymous.path} "
                                 "with the positions observed")
            seen_ids = Point(SEEN[variant], anonymous.seeds)
            if seen_ids.seeds != anonymous.seeds or not id_twins(seen, seen_ids):
                raise SystemExit(f"results_report: results/{seen.path} is not results/{seen_ids.path} "
                                 "without agent ids")
            seen = (seen, seen_ids)
        points[variant] = (anonymous, named, seen)
    return points


def lead_change(aet, et, aet_ids, et_ids):
    """AET-IPPO's lead over ET-IPPO with ids, and how it changes without them: "X: a change of ..."."""
    change = (aet.ret - et.ret) - (aet_ids.ret - et_ids.ret)
    se = math.hypot(aet.se, et.se, aet_ids.se, et_ids.se)
    return (f"{fmt(aet_ids.ret - et_ids.ret)}: a change of {fmt(change)} +- {fmt(se)} "
            f"({fmt(abs(change) / se, 1)} standard errors)")


def anonymous_long():
    """Each method's (without ids, with ids) Points at the hidden_anonymous sweep's longer budget
    (its `total_env_steps=` points, against the hidden_others sweep's of the same budget), or {}
    until every method has records there."""
    return anonymous_pairs(SEEN, "total_env_steps")


def anonymous_pairs(variants, key):
    """Each of `variants`' (without ids, with ids) Points at the hidden_anonymous sweep's `key=`
    points, against the hidden_others sweep's points of the same name, or {} until every variant
    has both. Fails unless each pair differs in the ids alone, seed for seed."""
    found = {}
    for variant in variants:
        for d in sorted((RESULTS / ANONYMOUS / variant).glob(f"{key}=*")):
            path = f"{ANONYMOUS}/{variant}/{d.name}"
            if not has_records(path) or not has_records(f"{HIDDEN}/{variant}/{d.name}"):
                continue
            anonymous = Point(path)
            named = Point(f"{HIDDEN}/{variant}/{d.name}", anonymous.seeds)
            if named.seeds != anonymous.seeds or not id_twins(anonymous, named):
                raise SystemExit(f"results_report: results/{path} is not results/{named.path} "
                                 "without agent ids")
            found[variant] = (anonymous, named)
    return found if len(found) == len(variants) else {}


def anonymous_long_observed(long):
    """Each method's (without ids, with ids) Points with the positions observed at the longer
    budget of `long` (the hidden_anonymous sweep's `<method>_observed` points there, against the
    hidden_others section's runs with ids at that budget, observed), or {} until every method has
    records there. Fails unless each is its hidden twin with the positions observed and its twin
    with ids without them."""
    if not long:
        return {}
    steps = long["ippo"][0].configs[0]["train"]["total_env_steps"]
    with_ids = hidden_settings(hidden_points()[0]).get("total_env_steps", {})
    found = {}
    for variant, (anonymous, _) in long.items():
        path = f"{ANONYMOUS}/{variant}_observed/total_env_steps={steps}"
        if not has_records(path) or variant not in with_ids or with_ids[variant][1] is None:
            return {}
        seen = Point(path, anonymous.seeds)
        ids = Point(with_ids[variant][1].path, anonymous.seeds)
        if seen.seeds != anonymous.seeds or not observed_twins(anonymous, seen):
            raise SystemExit(f"results_report: results/{seen.path} is not results/{anonymous.path} "
                             "with the positions observed")
        if ids.seeds != seen.seeds or not id_twins(seen, ids):
            raise SystemExit(f"results_report: results/{seen.path} is not results/{ids.path} without "
                             "agent ids")
        found[variant] = (seen, ids)
    return found


def anonymous_long_text(long, brief=False):
    """The hidden_anonymous runs at the longer budget in words ("" without them), `brief`ly
    (without the no-messages evaluation) for the README."""
    if not long:
        return ""
    (ippo, _), (et, et_ids), (aet, aet_ids) = (long[v] for v in SEEN)
    steps = aet.configs[0]["train"]["total_env_steps"]
    text = (f"At {steps / 1e6:g}M env steps (seeds {', '.join(map(str, aet.seeds))}), without ids: " + "; ".join(
        f"{label(v)} {a.r_se}" + ("" if v == "ippo" else f" at rate {a.rt}")
        + f" (with ids {n.r}, {level(a, n, 'its run with ids')})" for v, (a, n) in long.items())
        + f". AET-IPPO is {level(aet, et, 'ET-IPPO')}")
    if above(aet, et):
        text += (f" by {fmt(aet.ret - et.ret)} ({errors_apart(aet, et)} "
                 "standard errors of the difference)")
    text += f" and {level(aet, ippo, 'IPPO')}"
    if ippo.ret > aet.ret:
        text += f" (by {fmt(ippo.ret - aet.ret)}, at {aet.pct} of IPPO's decisions)"
    elif apart((aet.ret, aet.se), (ippo.ret, ippo.se)):
        seeds = lambda a: [x["eval_return_mean"] for x in a.summaries]
        every = (f"; every AET-IPPO seed, {fmt(min(seeds(aet)))} to {fmt(max(seeds(aet)))}, above every "
                 f"IPPO seed, {fmt(min(seeds(ippo)))} to {fmt(max(seeds(ippo)))}"
                 if min(seeds(aet)) > max(seeds(ippo)) else "")
        text += (f" by {fmt(aet.ret - ippo.ret)} ({errors_apart(aet, ippo)} "
                 f"standard errors{every}), deciding at {aet.pct} of the agent-steps: where only the messages "
                 "tell an agent which landmarks the others make for, AET-IPPO's agents outdo IPPO's, "
                 "which decide at every step but hear no one")
    text += ". "
    if above(aet, et):
        text += f"With ids the lead over ET-IPPO was {lead_change(aet, et, aet_ids, et_ids)}. "
    seen = anonymous_long_observed(long)
    if seen and not brief:
        (_, _), (et_seen, _), (aet_seen, _) = (seen[v] for v in SEEN)
        text += ("With the positions observed, still without ids: " + "; ".join(
            f"{label(v)} {a.r_se}" + ("" if v == "ippo" else f" at rate {a.rt}")
            + f" ({hiding(long[v][0], a)}; with ids {n.r}, {level(a, n, 'its run with ids')})"
            for v, (a, n) in seen.items())
            + f". There AET-IPPO is {level(aet_seen, et_seen, 'ET-IPPO')}")
        if above(aet, et) and not above(aet_seen, et_seen):
            text += (": its lead over ET-IPPO at this budget is where the positions are hidden, so "
                     "that only the messages say where the others are")
        text += ". "
    short = anonymous_points()
    if not brief and all(a.motions is not None and short[v][0].motions is not None for v, (a, _) in long.items()):
        budget = short["ippo"][0].configs[0]["train"]["total_env_steps"]
        text += ("Agent-episodes in which the agent never leaves its start: " + "; ".join(
            f"{label(v)} {a.still_pct} ({short[v][0].still_pct} at {budget / 1e6:g}M)" for v, (a, _) in long.items())
            + ". ")
    deaf = aet.heard_none
    if deaf is not None and not brief:
        text += (f"With no one hearing anyone its policies return {fmt(deaf[0])} +- {fmt(deaf[1])}, a "
                 f"{'loss' if aet.ret > deaf[0] else 'gain'} of {fmt(abs(aet.ret - deaf[0]))}. ")
    return text.rstrip()


def anonymous_warm():
    """ET-IPPO's and AET-IPPO's (without ids, with ids) Points with the positions hidden and the
    penalty warmed up (the hidden_anonymous sweep's `penalty_warmup=` points, against the
    hidden_others sweep's of the same warm-up), or {} until both have records there."""
    return anonymous_pairs(("et_ippo", "aet_ippo"), "penalty_warmup")


def anonymous_warm_text(points):
    """The hidden_anonymous runs with the penalty warmed up, in words ("" without them)."""
    warm = anonymous_warm()
    if not warm:
        return ""
    (et, et_ids), (aet, aet_ids) = warm["et_ippo"], warm["aet_ippo"]
    share = {a.configs[0]["trigger"]["penalty_warmup"] for pair in warm.values() for a in pair}
    if len(share) != 1:
        raise SystemExit("results_report: the hidden_anonymous warm-up runs differ in warm-up")
    base = {v: points[v][0] for v in warm}
    text = (f"With the penalty ramped up over the first {100 * share.pop():g}% of the env steps "
            "(`trigger.penalty_warmup`; the section on hidden positions, above), still without ids: "
            + "; ".join(f"{label(v)} {a.r_se} at rate {a.rt} ({level(a, base[v], 'its run without the warm-up')}, "
                        f"{base[v].r}; with ids {n.r}, {level(a, n, 'its run with ids')})"
                        for v, (a, n) in warm.items())
            + f". With the warm-up AET-IPPO is {versus_et(aet, et)}")
    if above(aet, et):
        text += f"; with ids its lead is {lead_change(aet, et, aet_ids, et_ids)}"
    text += f". It is {against_ippo(aet, points['ippo'][0])}"
    deaf = aet.heard_none
    if deaf is not None:
        text += (f". With no one hearing anyone the same AET-IPPO policies return {fmt(deaf[0])} +- "
                 f"{fmt(deaf[1])}, a {'loss' if aet.ret > deaf[0] else 'gain'} of {fmt(abs(aet.ret - deaf[0]))}")
    return text + "."


def anonymous_warm_brief(points):
    """AET-IPPO of the hidden_anonymous sweep with the penalty warmed up, against ET-IPPO and IPPO
    there, a sentence for the README ("" without the records)."""
    warm = anonymous_warm()
    if not warm:
        return ""
    (et, _), (aet, _) = warm["et_ippo"], warm["aet_ippo"]
    ippo = points["ippo"][0]
    text = (f"At {aet.configs[0]['train']['total_env_steps'] / 1e6:g}M env steps with the penalty ramped up "
            f"over the first {100 * aet.configs[0]['trigger']['penalty_warmup']:g}% of them AET-IPPO returns {aet.r_se} at rate {aet.rt} ({points['aet_ippo'][0].r} "
            f"without), {level(aet, et, 'ET-IPPO')} ({et.r}) and {level(aet, ippo, 'IPPO')} ({ippo.r})")
    if above(aet, ippo):
        text += f" at {aet.pct} of its decisions"
    return text + "."


def anonymous_text(points, brief=False):
    """The hidden_anonymous verdicts in words, for RESULTS, and `brief`ly (the hidden returns and
    AET-IPPO against the others) for the README."""
    (ippo, ippo_ids, _), (et, et_ids, _), (aet, aet_ids, _) = (points[v] for v in SEEN)
    parts = [f"{label(v)} {a.r_se}" + ("" if v == "ippo" else f" at rate {a.rt}")
             + f" (with ids {n.r}, {level(a, n, 'its run with ids')})" for v, (a, n, _) in points.items()]
    text = ("Without agent ids and with the others' positions hidden: " + "; ".join(parts) + ". ")
    text += (f"There AET-IPPO is {level(aet, et, 'ET-IPPO')} and {level(aet, ippo, 'IPPO')}"
             + (f" (by {fmt(ippo.ret - aet.ret)}, at {aet.pct} of IPPO's decisions)" if ippo.ret > aet.ret else "")
             + ". ")
    if above(aet, et):
        text += (f"AET-IPPO's lead over ET-IPPO is {fmt(aet.ret - et.ret)} "
                 f"({errors_apart(aet, et)} standard errors of the "
                 f"difference, {len(aet.seeds)} seeds); with ids it was {lead_change(aet, et, aet_ids, et_ids)}. ")
    if brief:
        return text.rstrip()
    if all(seen is not None for _, _, seen in points.values()):
        text += ("With the positions observed, still without ids: " + "; ".join(
            f"{label(v)} {seen.r_se}" + ("" if v == "ippo" else f" at rate {seen.rt}")
            + f" ({hiding(a, seen)}; with ids {ids.r}, {level(seen, ids, 'its run with ids')})"
            for v, (a, _, (seen, ids)) in points.items()) + ". ")
        if (not apart((points["ippo"][2][0].ret, points["ippo"][2][0].se),
                      (points["ippo"][2][1].ret, points["ippo"][2][1].se))
                and ippo.ret < ippo_ids.ret and apart((ippo.ret, ippo.se), (ippo_ids.ret, ippo_ids.se))):
            text += ("IPPO's agents lose by the ids' absence only where the positions are hidden, "
                     "consistent with the id standing in there for knowing where the others are. ")
        gains = [v for v, (a, n, (seen, ids)) in points.items() if above(a, n) and above(seen, ids)]
        if gains == ["aet_ippo"]:
            text += ("AET-IPPO alone returns measurably more without the ids than with them (by more "
                     "than two standard errors of the difference), with the positions hidden and "
                     "observed alike. ")
    seen_aet = points["aet_ippo"][2]
    if all(a.motions is not None for a, _, _ in points.values()):
        text += ("The share of agent-episodes in which the agent never leaves its start (What the "
                 "agents do, above): " + "; ".join(
                     f"{label(v)} {a.still_pct}" + (f" (with ids {n.still_pct})" if n.motions is not None else "")
                     for v, (a, n, _) in points.items()) + ". ")
    deaf = aet.heard_none
    if deaf is not None:
        ret, se, rate = deaf
        change = lambda a: f"{'a loss' if a.ret > a.heard_none[0] else 'a gain'} of {fmt(abs(a.ret - a.heard_none[0]))}"
        text += (f"Evaluated with no one hearing anyone (no_messages.json) the same AET-IPPO policies "
                 f"return {fmt(ret)} +- {fmt(se)} at rate {fmt(rate)}, {change(aet)}"
                 + (f" (with ids {change(aet_ids)})" if aet_ids.heard_none is not None else ""))
        if seen_aet is not None and seen_aet[0].heard_none is not None:
            text += f"; with the positions observed {fmt(seen_aet[0].heard_none[0])}, {change(seen_aet[0])}"
        text += ". "
    return text.rstrip()


def hidden_anonymous_section():
    """IPPO, ET-IPPO and AET-IPPO with the positions hidden and no agent ids, against the same
    with ids (and without ids with the positions observed, where trained)."""
    points = anonymous_points()
    if points is None:
        return
    anonymous = points["aet_ippo"][0]
    steps = anonymous.configs[0]["train"]["total_env_steps"]
    print("## Beyond the paper: AET where only the messages tell the agents apart (`simple_spread`)")
    print()
    print(fill(f"""Sweep file `configs/sweeps/{ANONYMOUS}.toml`; records in `results/{ANONYMOUS}/`. Rebuild
with `scripts/results.sh {ANONYMOUS}`. The parameters are shared across agents, and by default each
agent's input ends with a one-hot id (`model.agent_id`), with which agent i can learn to make for
"its" landmark without knowing where the others are, so that the id may stand in for the hidden
positions of the previous section. Here `model.agent_id = false` and `env.observe_others = false`: an
agent sees its own position and velocity and the landmarks, but neither where the others are nor
which agent it is, so only AET's messages can tell it which landmarks the others make for. {steps / 1e6:g}M env steps, seeds
{', '.join(map(str, anonymous.seeds))}; the rows with ids are the `{HIDDEN}` sweep's default points, and
at 10M its `total_env_steps=10000000` points (the same configs and seeds with ids)."""))
    print()
    print("| method | penalty | env steps | agent ids | others' positions | return | trigger rate | messages per agent-step | critic EV |")
    print("|---|---|---|---|---|---|---|---|---|")
    long = anonymous_long()
    for variant, (a, n, seen) in points.items():
        penalty = "-" if variant == "ippo" else f"{penalty_of(a):g}"
        rows = [("no", "hidden", a), ("yes", "hidden", n), ("no", "observed", seen and seen[0])]
        rows += [(ids, "hidden", q) for ids, q in zip(("no", "yes"), long.get(variant, ()))]
        rows += [("no", "observed", q) for q in anonymous_long_observed(long).get(variant, ())[:1]]
        for ids, which, q in rows:
            if q is not None:
                budget = q.configs[0]["train"]["total_env_steps"] / 1e6
                print(f"| {label(variant)} | {penalty} | {budget:g}M | {ids} | {which} | {q.r_se} | {q.rt} | "
                      f"{q.msgs} | {fmt(q.mean('explained_variance_last10'), 2)} |")
    print()
    print("Returns: the final evaluation's per-agent return, mean +- standard error over seeds.")
    print()
    print(textwrap.fill(anonymous_text(points), width=100, break_on_hyphens=False))
    print()
    if long:
        print(textwrap.fill(anonymous_long_text(long), width=100, break_on_hyphens=False))
        print()
    warm = anonymous_warm_text(points)
    if warm:
        print(textwrap.fill(warm, width=100, break_on_hyphens=False))
        print()
    unsigned = message_id_text()
    if unsigned:
        print(textwrap.fill(unsigned, width=100, break_on_hyphens=False))
        print()


def message_id_points():
    """The hidden_others sweep's AET-IPPO with the ids in its inputs but not in its messages
    (`message_id=false` and `message_id=false_<key>=<value>` points), with its twins: the same
    point with the ids in the messages too (hidden_others `default` or `<key>=<value>`) and without
    any ids (hidden_anonymous, the same): [(point, with ids, without ids)]. Fails unless each twin
    differs in the model's id keys alone, seed for seed."""
    found = []
    for d in sorted((RESULTS / HIDDEN / "aet_ippo").glob("message_id=false*")):
        if not has_records(f"{HIDDEN}/aet_ippo/{d.name}"):
            continue
        a = Point(f"{HIDDEN}/aet_ippo/{d.name}")
        rest = d.name.removeprefix("message_id=false").removeprefix("_") or "default"
        ids, none = (Point(f"{sweep}/aet_ippo/{rest}", a.seeds) for sweep in (HIDDEN, ANONYMOUS))
        model = lambda c: without(c, "model", lambda k, x: k in ("message_id", "agent_id"))
        for twin in (ids, none):
            if twin.seeds != a.seeds or any(model(c) != model(t) for c, t in zip(a.configs, twin.configs)):
                raise SystemExit(f"results_report: results/{twin.path} is not results/{a.path} "
                                 "with other ids")
        if any(c["model"].get("message_id", True) or not c["model"].get("agent_id", True)
               for c in a.configs):
            raise SystemExit(f"results_report: results/{a.path} is not a run with ids but none in "
                             "its messages")
        found.append((a, ids, none))
    return found


def message_id_text():
    """Whether AET-IPPO's gain from dropping the ids comes from the ids in its messages, a
    paragraph ("" without the records)."""
    parts = []
    for a, ids, none in message_id_points():
        warm = a.configs[0]["trigger"]["penalty_warmup"]
        ramp = (f"the penalty ramped over the first {100 * warm:g}%" if warm
                else "the penalty at its full value from the start")
        opening = ("Is it the id each message carries? With the ids in every input but left out of the "
                   "messages" if not parts else "With the ids left out of the messages")
        text = (f"{opening} (`model.message_id = false`, sweep `{HIDDEN}`, the positions hidden, "
                f"{ramp}, seeds {', '.join(map(str, a.seeds))}), "
                f"AET-IPPO returns {a.r_se} at rate {a.rt}: {level(a, ids, 'its runs with ids in the messages')} "
                f"({ids.r_se}) and {level(a, none, 'its runs without any ids')} ({none.r_se})")
        if above(a, ids) and not above(none, a):
            text += (": the id in the messages is what held AET-IPPO back, the attention keying on who "
                     "sent a message rather than on what it says")
        elif above(a, ids):
            text += ": the id in the messages accounts for part of the gap, the ids elsewhere for the rest"
        elif above(none, a):
            text += (": not the id in the messages; what costs AET-IPPO is the id in its own inputs "
                     "(its encoder's and its critic's)")
        else:
            text += ": too close to tell where the gap comes from"
        deaf = a.heard_none
        if deaf is not None:
            text += (f". Without the messages the same policies return {fmt(deaf[0])} +- {fmt(deaf[1])}, "
                     f"a {'loss' if a.ret > deaf[0] else 'gain'} of {fmt(abs(a.ret - deaf[0]))}")
        parts.append(text + ".")
    return " ".join(parts)


NO_MSG_ID = "simple_spread/aet_ippo_no_msg_id"


def observed_message_id_text():
    """AET-IPPO on simple_spread (the positions observed) with the sender's id left out of its
    messages, against its compared point with the id, seed for seed: a sentence ("" without the
    records). Fails unless the two differ in `model.message_id` alone."""
    if not has_records(f"{NO_MSG_ID}/lr=0.002_penalty=0.08"):
        return ""
    a = Point(f"{NO_MSG_ID}/lr=0.002_penalty=0.08")
    ids = Point("simple_spread/aet_ippo/lr=0.002_penalty=0.08", a.seeds)
    model = lambda c: without(c, "model", lambda k, x: k == "message_id")
    if (ids.seeds != a.seeds or any(model(c) != model(t) for c, t in zip(a.configs, ids.configs))
            or any(c["model"]["message_id"] for c in a.configs)
            or not all(c["model"].get("message_id", True) for c in ids.configs)):
        raise SystemExit(f"results_report: results/{a.path} is not results/{ids.path} without the "
                         "id in its messages")
    lifted = [h for h, with_ids, _ in message_id_points() if above(h, with_ids)]
    hidden = (f", which lifted AET-IPPO with the positions hidden and the penalty ramped over "
              f"{100 * lifted[0].configs[0]['trigger']['penalty_warmup']:g}% of the run (the section "
              "on hidden positions, below)" if lifted else "")
    return (f"With the sender's id left out of its messages (`model.message_id = false`, variant "
            f"`aet_ippo_no_msg_id`, {seed_list(a)}){hidden}, AET-IPPO at penalty 0.08 returns "
            f"{a.r_se} at rate {a.rt} with {a.msgs} messages per agent-step, "
            f"{level(a, ids, 'its runs with the id')} ({ids.r_se} at {ids.rt}). ")


def penalty_of(point):
    penalties = {c["trigger"]["penalty"] for c in point.configs}
    if len(penalties) != 1:
        raise SystemExit(f"results_report: the seeds of results/{point.path} differ in penalty")
    return penalties.pop()


def hidden_text(points, others):
    """The hidden_others verdicts in words, for RESULTS and the README."""
    cost = {v: h.ret - s.ret for v, (h, s) in points.items()}
    spread = {v: math.hypot(h.se, s.se) for v, (h, s) in points.items()}
    (ippo, _), (et, et_seen), (aet, aet_seen) = points["ippo"], points["et_ippo"], points["aet_ippo"]
    penalty = penalty_of(aet)
    if penalty_of(et) != penalty:
        raise SystemExit("results_report: the hidden ET-IPPO and AET-IPPO differ in penalty")
    parts = [f"{label(v)} {'+' if cost[v] >= 0 else ''}{fmt(cost[v])} "
             f"({level(h, s, 'its run with them observed')})" for v, (h, s) in points.items()]
    text = "Hiding the others' positions changes the return by: " + "; ".join(parts) + ". "
    text += (f"With them hidden and penalty {penalty:g} AET-IPPO returns {aet.r_se} at rate {aet.rt}, "
             f"{level(aet, et, 'ET-IPPO')} ({et.r_se} at {et.rt}) and {level(aet, ippo, 'IPPO')} "
             f"({ippo.r_se}); with them observed it is {level(aet_seen, et_seen, 'ET-IPPO')} "
             f"({aet_seen.r_se} against {et_seen.r_se}). ")
    if above(aet, et):
        text += "The messages make up for part of what is hidden. "
    else:
        costs = [(cost[v], spread[v]) for v in ("aet_ippo", "et_ippo")]
        gap = ("not measurably different from" if not apart(*costs)
               else "smaller than" if cost["aet_ippo"] > cost["et_ippo"] else "larger than")
        text += (f"AET-IPPO's loss from hiding is {gap} ET-IPPO's, but the messages do not lift it "
                 "above ET-IPPO at this budget. ")
    # The same methods at another penalty, when both have records there.
    by_penalty = {}
    for variant in ("et_ippo", "aet_ippo"):
        for a in others[variant]:
            by_penalty.setdefault(penalty_of(a), {})[variant] = a
    for q, pair in sorted(by_penalty.items()):
        if len(pair) < 2:
            continue
        et_q, aet_q = pair["et_ippo"], pair["aet_ippo"]
        rates = ("more often" if et_q.rate > et.rate and aet_q.rate > aet.rate
                 else "less often" if et_q.rate < et.rate and aet_q.rate < aet.rate
                 else "at other rates")
        rises = above(et_q, et)
        if not apart((et_q.ret, et_q.se), (et.ret, et.se)):
            change = f"level with its return at penalty {penalty:g}"
        else:
            change = (f"its return {'rises' if rises else 'falls'} by {fmt(abs(et_q.ret - et.ret))} "
                      f"from penalty {penalty:g}")
        text += (f"At penalty {q:g} the agents decide {rates}: ET-IPPO returns {et_q.r_se} at rate "
                 f"{et_q.rt} ({change}, {level(et_q, ippo, 'IPPO')}) and AET-IPPO {aet_q.r_se} at "
                 f"{aet_q.rt}, {level(aet_q, et_q, 'ET-IPPO')} at the same penalty. ")
        seen_q = {penalty_of(a): a for a in others[OBSERVED]}.get(q)
        if seen_q is not None:
            cost_q = et_q.ret - seen_q.ret
            spread_q = math.hypot(et_q.se, seen_q.se)
            against = ("not measurably different from" if not apart((cost_q, spread_q), (cost["et_ippo"], spread["et_ippo"]))
                       else "smaller than" if cost_q > cost["et_ippo"] else "larger than")
            text += (f"With the positions observed ET-IPPO at penalty {q:g} returns {seen_q.r_se} at rate "
                     f"{seen_q.rt} ({level(seen_q, et_seen, f'its run at penalty {penalty:g}')}): hiding "
                     f"{'costs it' if cost_q <= 0 else 'gains it'} {fmt(abs(cost_q))} at penalty {q:g}, "
                     f"{against} the {fmt(-cost['et_ippo'])} it costs at penalty {penalty:g}. ")
        aet_above = above(aet_q, et_q)
        if rises and rates == "more often" and not aet_above:
            coef = aet.configs[0]["algo"]["trigger_ent_coef"]
            text += ("At this budget more decisions raise the return where the messages do not: "
                     "AET-IPPO's attention, its agents' only source of where the others are, does not "
                     "give a better return than ET-IPPO, whose agents have no such source, at the "
                     f"configs' trigger-entropy bonus ({coef:g}). ")
    return text.rstrip()


README = ROOT / "README.md"
README_BEGIN = ("<!-- From here to the end marker: written by `python3 scripts/results_report.py --readme`"
                " from the records; do not edit by hand. -->")
README_END = "<!-- End of the results written from the records. -->"


def bullet(text):
    return fill(text, width=98, first="- ", rest="  ")


def warmup_pinned():
    """The sweeps whose files pin `trigger.penalty_warmup` to 0 for every run."""
    return sorted(p.stem for p in SWEEPS.glob("*.toml")
                  if tomllib.loads(p.read_text()).get("set", {}).get("trigger.penalty_warmup") == 0)


def comparison_sweeps():
    """The sweeps whose points are alternatives of one method, with targets and claims."""
    return sorted(p.stem for p in SWEEPS.glob("*.toml")
                  if p.stem not in SCALING
                  and p.stem not in (HOLDING, LONG, EVERY_STEP, WARMUP, WARMUP_TASKS, AET_LR,
                                     AET_ENTROPY, HIDDEN, ANONYMOUS))


def readme_summary():
    """The README's summary of the results: bullets, each figure from the records."""
    all_groups = {name: group(load_runs(name)) for name in comparison_sweeps() if load_runs(name)}
    with contextlib.redirect_stdout(io.StringIO()):
        met = {name: targets(name, point_stats(groups), groups) for name, groups in all_groups.items()}
        figures = claims(all_groups)
    out = []

    def ev(sweeps, ia2c):
        values = [r["explained_variance_last10"] for name in sweeps for r in load_runs(name)
                  if r["variant"].endswith("ia2c") == ia2c]
        return f"{min(values):.2f}-{max(values):.2f}"

    out.append(bullet(f"""The update was reworked at the root (docs/ALGORITHM.md): the time limit ends the
return and the critic sees the time, value targets are normalised, the policy's and the critic's
gradients are clipped apart. The critic's explained variance over the last 10 updates is
{ev(["simple_spread"], False)} on `simple_spread`, {ev(["simple_reference"], False)} on `simple_reference` and
{ev(["single_integrator", "matrix_game"], False)} on the integrator and the matrix game with PPO
({ev(["single_integrator"], True)} with IA2C's one gradient step per batch; it stayed about 0 in every
event-triggered run before)."""))

    # The MPE tasks: IPPO's best, each triggered method's chosen point, the targets.
    def mpe(name, extra):
        groups = all_groups[name]
        at = lambda key: Point(f"{name}/{key[0]}/{key[1]}")
        ippo = at(chosen(groups, "ippo"))
        anchors = "; ".join(f"{who} {value:g}" for who, value in ANCHOR_RETURNS[name].items())
        text = (f"`{name}`, 10M env steps, per-agent return of the final policy "
                f"({int(ippo.summaries[0]['eval_episodes'])}-episode evaluations): IPPO {ippo.r_se} "
                f"({len(ippo.seeds)} seeds; {anchors})")
        # Each target as `targets` measured it (its point, on the seeds both points have).
        for variant, other, key, gap, ok in met[name]:
            if key is None:
                low = min((k for k in groups if k[0] == variant), key=lambda k: at(k).rate)
                text += (f"; {label(variant)}: no point at rate <= {RATE_CAP} (its lowest, `{low[1]}`, "
                         f"{at(low).r_se} at {at(low).pct})")
                continue
            mine = at(key)
            goal = "within 5% of " if (variant, other, "within5") in TARGETS[name] else "at least "
            text += (f"; {label(variant)} {mine.r_se} deciding at {mine.pct} of the agent-steps "
                     f"({'' if key[1] == 'default' else f'`{key[1]}`, '}{len(mine.seeds)} seeds): {abs(gap):.1f}% "
                     f"{'below' if gap <= 0 else 'above'} {label(other)} on the same seeds, "
                     f"target ({goal}{label(other)} at a rate <= {RATE_CAP}) "
                     f"{'met' if ok else 'not met'}")
        return bullet(text + "." + extra)

    holding = Point("holding/et_ippo/total_env_steps=10000000")
    ippo_same = Point("simple_spread/ippo/lr=0.002", holding.seeds)
    ippo_3m = Point("holding/ippo/total_env_steps=3000000")
    decisions = holding.decisions
    mappo, et_mappo = Point("simple_spread/mappo/default"), Point("simple_spread/et_mappo/default")
    out.append(mpe("simple_spread", f""" What the gap is made of (sweep `holding`, {len(holding.seeds)} seeds,
without the warm-up, `etmapg eval --every-step`): at 10M env steps ET-IPPO's own action policy deciding at every step
returns {fmt(holding.every)} against {holding.r} as trained, so the holds cost
{fmt(holding.every - holding.ret)}, {100 * (holding.every - holding.ret) / (ippo_same.ret - holding.ret):.0f}% of the
gap to IPPO; the rest is learning: the action head learns only from the events, and ET-IPPO at 10M
({decisions / 1e6:.1f}M decisions per agent) returns {holding.r}, {level(holding, ippo_3m, "IPPO at 3M")}
({ippo_3m.r}). The MAPPO ablation ({len(mappo.seeds)} seeds each): MAPPO {mappo.r_se};
ET-MAPPO {et_mappo.r_se} at {et_mappo.pct}, {below(et_mappo.ret, mappo.ret)}% below MAPPO.{long_budget_brief()}{warmup_brief()}"""))
    out.append(mpe("simple_reference", ""))

    if figures.get("integrator_cut") is not None and figures.get("saved"):
        low, high = figures["saved"]
        verdict = lambda name: (
            (("both" if len(figures[name]) == 2 else " and ".join(figures[name])) + " within 5% of IPPO"
             if all(x > -5 for x in figures[name].values())
             else " and ".join(w for w, x in figures[name].items() if x <= -5) + " more than 5% below IPPO")
            + "".join(f", {who} with no point at rate <= {RATE_CAP}" for who in figures[f"{name}_capless"]))
        out.append(bullet(f"""docs/RESULTS.md also sets each of the paper's claims beside these records: on
the integrator the triggered methods cut decisions by at least {figures["integrator_cut"]:.0f}% (the paper: at
least 60%), every triggered method saves {low:.0f}-{high:.0f}% of the policy evaluations in training (the
paper: up to 50%); on `simple_reference` {verdict("simple_reference")}, on `simple_spread`
{verdict("simple_spread")}."""))

    integ = lambda v: Point(f"single_integrator/{v}")
    game = lambda v: Point(f"matrix_game/{v}/default")
    all_met = all(ok for name in ("single_integrator", "matrix_game") for *_, ok in met.get(name, []))
    out.append(bullet(f"""The integrator chain (500k env steps, {len(integ("ippo/default").seeds)} seeds): IPPO
{integ("ippo/default").r}, ET-IPPO {integ("et_ippo/default").r} deciding at {integ("et_ippo/default").pct} of the
agent-steps, AET-IPPO {integ("aet_ippo/default").r} at {integ("aet_ippo/default").pct}; MAPPO
{integ("mappo/default").r}, ET-MAPPO {integ("et_mappo/default").r} at {integ("et_mappo/default").pct}, AET-MAPPO
{integ("aet_mappo/default").r} at {integ("aet_mappo/default").pct}. IA2C {integ("ia2c/default").r}; at IPPO's
penalty (0.005) ET-IA2C decides at {integ("et_ia2c/penalty=0.005").pct}, at 0.02 (IA2C's default) ET-IA2C gets
{integ("et_ia2c/penalty=0.02").r} at {integ("et_ia2c/penalty=0.02").pct} and AET-IA2C {integ("aet_ia2c/penalty=0.02").r}
at {integ("aet_ia2c/penalty=0.02").pct}. The penalty game ({len(game("ippo").seeds)} seeds): IPPO {game("ippo").r},
ET-IPPO {game("et_ippo").r} at {game("et_ippo").pct}, AET-IPPO {game("aet_ippo").r} at {game("aet_ippo").pct} (the
optimum is 50). {"Every" if all_met else "Not every"} integrator and matrix target is met."""))

    team = lambda v, n: Point(f"team_size/{v}/n_agents={n}")
    radius = lambda r: Point(f"comm_radius/aet_ippo/comm_radius={r}")
    six = team("aet_ippo", 6)
    ratio = lambda a, b: fmt(a.mean("messages_per_agent_step") / b.mean("messages_per_agent_step"), 1)
    counts = sorted({len(runs) for sweep in ("team_size", "comm_radius")
                     for runs in group(load_runs(sweep)).values()})
    words = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five"}
    seed_range = words.get(counts[0], str(counts[0])) if len(counts) == 1 else (
        f"{words.get(counts[0], counts[0])} to {words.get(counts[-1], counts[-1])}")
    out.append(bullet(f"""Beyond the paper (5M env steps, sweeps `team_size` and `comm_radius`, {seed_range}
seeds, docs/RESULTS.md): with 6 agents on `simple_spread` IPPO {team("ippo", 6).r}, ET-IPPO
{team("et_ippo", 6).r} at {team("et_ippo", 6).pct}, AET-IPPO {six.r} at {six.pct} on the complete graph with
{six.msgs} messages per agent-step; on graphs of radius 0.25, 0.5 and 1 AET-IPPO gets
{", ".join(f"{radius(r).r} at {radius(r).pct} with {radius(r).msgs}" for r in ("0.25", "0.5", "1"))}. With 10
agents IPPO {team("ippo", 10).r}, ET-IPPO {team("et_ippo", 10).r} at {team("et_ippo", 10).pct}, AET-IPPO
{team("aet_ippo", 10).r} at {team("aet_ippo", 10).pct}, and on the radius-0.5 graph {team("aet_ippo_radius", 10).r}
with {ratio(team("aet_ippo", 10), team("aet_ippo_radius", 10))} times fewer messages. With 20 agents IPPO
{team("ippo", 20).r}, ET-IPPO {team("et_ippo", 20).r} at {team("et_ippo", 20).pct} (at the penalty tuned for 3;
{seeds_each(team("ippo", 20), team("et_ippo", 20))}), AET-IPPO {team("aet_ippo", 20).r} ({seed_list(team("aet_ippo", 20))}, where
ET-IPPO {Point(team("et_ippo", 20).path, team("aet_ippo", 20).seeds).r}), on the radius-0.5 graph {team("aet_ippo_radius", 20).r} with
{ratio(team("aet_ippo", 20), team("aet_ippo_radius", 20))} times fewer messages. With 3 agents at this half
budget IPPO {team("ippo", 3).r}, ET-IPPO {team("et_ippo", 3).r}, AET-IPPO {team("aet_ippo", 3).r}."""))

    cont = lambda q: Point(f"continuous/{q}")
    held = Point("holding/continuous_et_ippo/total_env_steps=3000000")
    out.append(bullet(f"""Continuous actions (sweep `continuous`, {len(cont("spread_ippo/default").seeds)} seeds): on
`simple_spread` IPPO {cont("spread_ippo/default").r} at 3M and {cont("spread_ippo/total_env_steps=10000000").r} at
10M env steps, ET-IPPO {cont("spread_et_ippo/default").r} deciding at {cont("spread_et_ippo/default").pct} at 3M and
{cont("spread_et_ippo/total_env_steps=10000000").r} at {cont("spread_et_ippo/total_env_steps=10000000").pct} at 10M;
at 3M its holds cost {fmt(held.every - held.ret)} (sweep `holding`). On the integrator chain IPPO
{cont("integrator_ippo/default").r}; at a penalty of 0.05 ET-IPPO {cont("integrator_et_ippo/penalty=0.05").r} at
{cont("integrator_et_ippo/penalty=0.05").pct}, ET-MAPPO {cont("integrator_et_mappo/penalty=0.05").r}, AET-IPPO
{cont("integrator_aet_ippo/penalty=0.05").r}, ET-IA2C {cont("integrator_et_ia2c/penalty=0.05").r} (IA2C
{cont("integrator_ia2c/default").r})."""))

    found = hidden_points()
    if found:
        aet = found[0]["aet_ippo"][0]
        steps = aet.configs[0]["train"]["total_env_steps"]
        out.append(bullet(f"""With the other agents' positions hidden from the observation
(`env.observe_others = false`, sweep `{HIDDEN}`, {steps / 1e6:g}M env steps, {len(aet.seeds)} seeds), where only AET's
messages say where the others are. {hidden_text(*found)} {hidden_brief(found[0])}
{shortfall_brief(found[0], found[1], hidden_settings(found[0]))}"""))
    anonymous = anonymous_points()
    if anonymous:
        aet = anonymous["aet_ippo"][0]
        out.append(bullet(f"""With the positions hidden and no agent ids (`model.agent_id = false`,
sweep `{ANONYMOUS}`, {aet.configs[0]["train"]["total_env_steps"] / 1e6:g}M env steps, {len(aet.seeds)} seeds), where
only AET's messages tell an agent which landmarks the others make for. {anonymous_text(anonymous, brief=True)}
{anonymous_long_text(anonymous_long(), brief=True)} {anonymous_warm_brief(anonymous)}"""))

    share = {q: Point(f"every_step/et_ippo/every_step_share={q}") for q in ("0.25", "0.5")}
    base = Point("holding/et_ippo/total_env_steps=3000000")
    long_share = Point("every_step/et_ippo/total_env_steps=10000000_every_step_share=0.25")
    long_base = Point("holding/et_ippo/total_env_steps=10000000", long_share.seeds)
    gone = not apart((long_share.ret, long_share.se), (long_base.ret, long_base.se))
    out.append(bullet(f"""Training the action head on more decisions (sweep `every_step`, 3M env steps,
{len(base.seeds)} seeds): with `trigger.every_step_share = 0.25` (a quarter of the training instances decide at
every step) ET-IPPO on `simple_spread` returns {share["0.25"].r} at a trigger rate of {share["0.25"].pct},
against {base.r} at {base.pct} without; at 0.5, {share["0.5"].r} at {share["0.5"].pct}. Without the share its
action policy returns {fmt(base.every)} even deciding at every step. At 10M (seeds
{", ".join(map(str, long_share.seeds))}) {long_share.r} at {long_share.pct} against {long_base.r} on the same seeds
without{": the gain is gone" if gone else ""}.{every_step_aet_text()}"""))
    return "\n".join(out)


def every_step_aet_text():
    """AET-IPPO's every_step runs for the README, once all three shares have records."""
    paths = [f"every_step/aet_ippo/every_step_share={q}" for q in ("0", "0.25", "0.5")]
    if not all(any((RESULTS / path).glob("seed*/summary.json")) for path in paths):
        return ""
    none, quarter, half = (Point(path) for path in paths)
    return (f" AET-IPPO at 3M ({len(none.seeds)} seeds): {none.r} at {none.pct} without the share, "
            f"{quarter.r} at {quarter.pct} with 0.25, {half.r} at {half.pct} with 0.5.")


def write_readme(check):
    """Rewrites the README's generated block (or, with check, fails if it is not current)."""
    text = README.read_text()
    start, end = text.index(README_BEGIN) + len(README_BEGIN), text.index(README_END)
    new = text[:start] + "\n" + readme_summary() + "\n" + text[end:]
    if check:
        if new != text:
            raise SystemExit("README.md: the results summary is not what the records give; run "
                             "python3 scripts/results_report.py --readme")
        print("README.md: the results summary matches the records")
    elif new != text:
        README.write_text(new)
        print("README.md: results summary rewritten")


def main():
    print("# Results")
    print()
    print("Generated by `scripts/results.sh` (which trains the sweeps of `configs/sweeps/`) and")
    print("`scripts/results_report.py` (which writes this page) from the records under `results/`.")
    print("`scripts/results.sh --report-only` rebuilds every table and figure here from the committed")
    print("records without training: each sweep's table is `etmapg report`'s (its figures are in")
    print("`docs/report/`), the curves are `etmapg plot`'s, and the targets and claims are worked out")
    print("from the sweeps' `sweep.csv`.")
    print("Every method in a comparison runs the same update (epochs, minibatches, learning rate,")
    print("env steps); the tables show every point tried, so that the chosen configs can be checked")
    print("against the rest. A record reproduces bit for bit with the code of the commit that added it")
    print("(`scripts/check_records.py` checks a record's first update against a fresh training).")
    print()
    pinned = warmup_pinned()
    print(fill(f"""A learned trigger ramps its penalty up over the first part of a run by default (the
section "The penalty warm-up, a learned trigger's default"). The sweeps trained before that default
pin the warm-up to 0 in their sweep files, so their runs keep the penalty at its full value from
the start (where a variant sets a warm-up, it says so): {", ".join(f"`{n}`" for n in pinned)}."""))
    print()
    names = comparison_sweeps()
    all_groups = {}
    for name in names:
        result = section(name)
        if result:
            targets(name, result[0], result[2])
            all_groups[name] = result[2]
    claims(all_groups)
    warmup_section()
    holding_section()
    long_budget_section()
    every_step_section()
    hidden_others_section()
    hidden_anonymous_section()
    if any((RESULTS / name / "sweep.csv").exists() for name in SCALING):
        print("## Beyond the paper: larger teams, range-limited communication, continuous actions")
        print()
        print("The paper tests at most three agents, on a complete communication graph, with discrete")
        print("actions. These sweeps train `simple_spread` with more agents, AET on graphs that follow the")
        print("agents' positions (`trigger.comm_graph`, docs/ALGORITHM.md section 2), and IPPO and ET-IPPO")
        print("with continuous actions (`env.continuous_actions`).")
        print()
        for name in SCALING:
            section(name)
    print("## Earlier results")
    print()
    old = {v: Point(f"history/simple_spread/{v}") for v in ("ippo", "et_ippo", "aet_ippo")}
    first = old["ippo"].summaries[0]
    print(fill(f"""`results/history/` keeps the records of the earlier update (before the time-limit, value
normalisation and gradient-clip changes of docs/ALGORITHM.md): there the critic's explained variance
stayed about 0 in every event-triggered run, and ET-IPPO and AET-IPPO needed 8 PPO epochs to reach
IPPO's 4-epoch return on simple_spread (IPPO {old["ippo"].r}, ET-IPPO {old["et_ippo"].r} at rate
{old["et_ippo"].rt}, AET-IPPO {old["aet_ippo"].r} at {old["aet_ippo"].rt}, {len(old["ippo"].seeds)} seeds,
{first["env_steps"] / 1e6:.0f}M env steps, {first["eval_episodes"]}-episode evaluations). They are
history, not the headline: their configs train with the update of their own commits."""))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--readme", action="store_true",
                        help="rewrite the README's results summary from the records instead")
    parser.add_argument("--check-readme", action="store_true",
                        help="fail if the README's results summary is not what the records give")
    args = parser.parse_args()
    if args.readme or args.check_readme:
        write_readme(check=args.check_readme)
    else:
        main()
