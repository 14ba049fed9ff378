"""The seed paper's claims, each checked against the reproduction's finished runs.

    priorzoo claims --reports reports --out reports/claims.md

A claim is a sentence of the paper, the figure (suite) whose runs test it, and one or more checks;
it is as reproduced as its weakest check. Two kinds of check, both fixed before the runs finish:

* `Better(x, y, score)`: runs of x score higher than runs of y. The measure is the probability
  of improvement P(x > y) over the tasks (per task, over all pairs of seeds; ties count half)
  with a stratified-bootstrap 95% CI. Reproduced when the CI lies above 0.5, not reproduced
  (refuted) when it lies below, **inconclusive** otherwise: a point estimate alone gives no
  verdict (a CI of zero width, where on each task every pair of runs compares alike, is named as
  such in the table). `score`: "auc", the run's mean success over its evaluations (sample efficiency), or
  "final", its last evaluation's. `tasks` names the tasks a claim is about: each one's P is
  shown, and the check is reproduced only if each is above 0.5 (a tie on one named task caps it
  at partly, whatever the mean). `matched_values`: x and y differ in their value prior, and the
  comparison means something only at one scale: each value's span along the value meter's expert
  episodes (value_goal - value_start, from reset to success, in REPORTS/<figure>/value_quality.csv:
  `priorzoo priors eval VALUE_SPEC --task T --out` writes it) must agree within a factor of
  VALUE_SPAN_RATIO on every task, else the check is inconclusive.
* `Solves(x, n)`: x solves at least n tasks, solved as in every report (priorzoo.report.stats:
  the seed-mean success at 100% at an evaluation and at the next one, never below 90% after; a
  run that first reaches 100% at its last evaluation has not solved it). Reproduced at n or
  more, partly at half of n or more, not reproduced below.

The "differs" column names the configuration of every method a claim compares: its preset in
priorzoo/presets.toml (or "no preset" and its settings) and where that preset was chosen.

A check whose variants have no finished run in the figure's directory is "not run yet", and so is
its claim when no check of it has run; a claim with some checks measured and others not yet is
"in progress". Only runs that reached their frames count (a run in progress would pull its seed mean
down), so the table can be rendered at any point of a long reproduction; a check measured on
fewer tasks than its figure's suite holds, or on fewer seeds of a task than the suite runs, is
"in progress" (its numbers so far are shown), unless nothing the runs still to come could change
it (a `Solves` already met on tasks that have all their seeds: more seeds can unsolve a task).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from priorzoo.bench.suite import run_directory
from priorzoo.config import TrainConfig, make_config
from priorzoo.files import atomic_write
from priorzoo.methods import get_method
from priorzoo.priors.quality import value_spans
from priorzoo.rundir import CONFIG

VERDICTS = ("not run yet", "in progress", "not reproduced", "inconclusive", "partly", "reproduced")  # worst first
VALUE_SPAN_RATIO = 1.25  # two value priors are at one scale when their spans differ by at most this factor
VALUE_QUALITY = "value_quality.csv"  # a `priorzoo priors eval` table of the figure's value priors


@dataclass(frozen=True)
class Better:
    x: str
    y: str
    score: str = "auc"
    tasks: tuple[str, ...] | None = None  # only these tasks (default: every task both ran)
    matched_values: bool = False  # x and y differ in their value prior: judged only at one scale

    def check(self, table: pd.DataFrame, suite: SuiteShape | None = None, spans: pd.DataFrame | None = None
              ) -> tuple[str, str]:  # fmt: skip
        """`suite`: what the figure's suite runs (None: judge on what is there); `spans`: the
        figure's value spans (for `matched_values`)."""
        from priorzoo.report.stats import (
            final_scores,
            mean_scores,
            probability_of_improvement,
            probability_of_improvement_ci,
            scores_by_task,
        )

        if self.tasks is not None:
            table = table[table.task.isin(self.tasks)]
        scores = scores_by_task({"auc": mean_scores, "final": final_scores}[self.score](table))
        x, y = scores.get(self.x, {}), scores.get(self.y, {})
        common = [t for t in x if t in y]
        if not common:
            return "not run yet", f"P({self.x} > {self.y}): no task with finished runs of both"
        p, low, high = probability_of_improvement_ci(x, y, rng=0)
        runs = f"{len(common)} task(s), {sum(len(x[t]) for t in common)} vs {sum(len(y[t]) for t in common)} runs"
        verdict = "reproduced" if low > 0.5 else "not reproduced" if high < 0.5 else "inconclusive"
        measured = f"P({self.x} > {self.y}) = {p:.2f} [{low:.2f}, {high:.2f}] on {self.score} ({runs})"
        if f"{low:.2f}" == f"{high:.2f}":  # a reader would otherwise suspect a bug
            measured += "; zero-width CI: on each task every pair of runs compares alike, and runs are resampled within a task"
        if self.tasks is not None:  # a claim about named tasks holds on each: a tie cannot hide in the mean
            per_task = {t: probability_of_improvement({t: x[t]}, {t: y[t]}) for t in sorted(common)}
            measured += "; " + ", ".join(f"{t} {q:.2f}" for t, q in per_task.items())
            if verdict == "reproduced" and min(per_task.values()) <= 0.5:
                verdict = "partly"
        if self.matched_values and (mismatch := self.scale_mismatch(table, common, spans)):
            verdict, measured = "inconclusive", f"{measured}; {mismatch}"
        if suite is not None and (len(common) < (len(self.tasks) if self.tasks is not None else suite.tasks)
                                  or suite.short_of_seeds(self.x, map(len, x.values()))
                                  or suite.short_of_seeds(self.y, map(len, y.values()))):
            verdict = "in progress"
        return verdict, measured

    def scale_mismatch(self, table: pd.DataFrame, tasks: list[str], spans: pd.DataFrame | None) -> str | None:
        """Why the value priors of x and y are not at one scale on `tasks` (None: they are)."""
        if spans is None:
            return f"value scales not measured ({VALUE_QUALITY} missing)"
        span = spans.set_index(["value", "task"]).span
        for task in tasks:
            rows = table[table.task == task]
            values = {v: rows[rows.variant == v].value.unique() for v in (self.x, self.y)}
            if any(len(v) != 1 for v in values.values()):
                return f"value scales not compared on {task}: {self.x} or {self.y} uses several value priors"
            a, b = (f"value={values[v][0]}" for v in (self.x, self.y))
            if (a, task) not in span.index or (b, task) not in span.index:
                return f"value scales not measured on {task} ({VALUE_QUALITY} lacks {a} or {b})"
            ratio = abs(span[(a, task)]) / max(abs(span[(b, task)]), 1e-12)
            if not 1 / VALUE_SPAN_RATIO <= ratio <= VALUE_SPAN_RATIO:
                return (f"value scales differ on {task}: span {span[(a, task)]:.2f} ({a}) vs "
                        f"{span[(b, task)]:.2f} ({b})")  # fmt: skip
        return None


@dataclass(frozen=True)
class Solves:
    x: str
    tasks: int

    def check(self, table: pd.DataFrame, suite: SuiteShape | None = None, spans: pd.DataFrame | None = None
              ) -> tuple[str, str]:  # fmt: skip
        """`suite`: what the figure's suite runs (None: judge on what is there)."""
        from priorzoo.report.stats import frames_to_threshold

        runs = table[table.variant == self.x]
        if runs.empty:
            return "not run yet", f"{self.x}: no finished run"
        ft = frames_to_threshold(runs)
        solved = ft.dropna(subset=["solved_at"])
        frames = sorted(int(f) for f in solved.solved_at)
        median = f", median {pd.Series(frames).median() / 1000:g}k frames" if frames else ""
        n = len(solved)
        verdict = "reproduced" if n >= self.tasks else "partly" if n >= math.ceil(self.tasks / 2) else "not reproduced"
        if suite is not None and (len(ft) < suite.tasks or suite.short_of_seeds(self.x, ft.n_seeds)):
            held = (ft.n_seeds >= suite.seeds_of(self.x)) & ft.solved_at.notna()
            if held.sum() < self.tasks:  # the runs still to come may solve more tasks, or unsolve one
                verdict = "in progress"
        seeds = f"{int(ft.n_seeds.min())}-{int(ft.n_seeds.max())}" if ft.n_seeds.nunique() > 1 else str(ft.n_seeds.iloc[0])
        return verdict, f"{self.x} solves {n} of {len(ft)} task(s){median} ({seeds} seed(s); claim: >= {self.tasks})"


@dataclass(frozen=True)
class Claim:
    text: str
    figure: str  # the suite; its runs are in REPORTS/<figure>/
    checks: tuple[Better | Solves, ...]
    differs: str  # what differs from the paper's setup
    # shown beside the judged rows but not counted: an earlier setup of the same claim (a
    # privileged value, or FAC's cpu preset in the ablations)
    reference: bool = False


CPU = "state agent, 100k frames (paper: pixels, up to 1M), 3 seeds"
LEARNED = "policy discretized-50, learned progress value (value=progress)"
LEARNED_VIP = "policy discretized-50, learned in-domain VIP value"  # the first Fig. 3's
PRIVILEGED = "reference: value held at the privileged goal-distance (a hand-designed shaping)"


def _ablation_claims(figure: str, setup: str, reference: bool) -> tuple[Claim, ...]:
    return (
        Claim("The success prior matters most: removing it hurts more than removing either other prior", figure,
              (Better("no policy prior", "no success prior"), Better("no value prior", "no success prior")),
              setup, reference),
        Claim("The policy prior is needed on the hard tasks (bin-picking, door-open)", figure,
              (Better("FAC", "no policy prior", "final", ("bin-picking", "door-open")),), setup, reference),
        Claim("The value prior makes learning more sample-efficient", figure, (Better("FAC", "no value prior"),),
              setup, reference),
    )  # fmt: skip


CLAIMS = (
    Claim("FAC is more sample-efficient than DrQ-v2 with Meta-World's dense reward", "fig2",
          (Better("FAC", "DrQ-v2 (dense reward)"),), f"{CPU}; the distilled policy trained here"),
    Claim("FAC reaches 100% success on 7 of 8 tasks without a hand-designed reward", "fig2",
          (Solves("FAC", 7),), f"{CPU} (paper: 7 of 8 within 200k frames)"),
    Claim("FAC beats DrQ-v2 given only the 0/1 success reward", "fig2",
          (Better("FAC", "DrQ-v2 (success only)", "final"),), CPU),
    # Fig. 3 judged on FAC made of the paper's three mechanisms (preset `mechanisms`, chosen on the
    # tuning tasks), one prior removed at a time; the cpu preset's ablation beside it
    *_ablation_claims("fig3_mechanisms", f"{CPU}; {LEARNED}; FAC of the paper's three mechanisms only", False),
    *_ablation_claims("fig3", f"{CPU}; {LEARNED_VIP}; reference: FAC's cpu preset, whose ablations also remove "
                      "the prior uses tied to the removed prior", True),
    Claim("FAC is robust to noisy priors: with 20% or 50% uniform noise in the discretized policy it "
          "still reaches 100% on many tasks", "fig5",
          (Solves("discretized-20 (learned value)", 5), Solves("discretized-50 (learned value)", 5)),
          f"{CPU}; learned progress value"),
    Claim("Better policy priors make FAC more sample-efficient", "fig5",
          (Better("discretized-20 (learned value)", "discretized-50 (learned value)"),),
          f"{CPU}; learned progress value; only discretized-20 against -50 (expert and discretized: reference row)"),
    Claim("A better (oracle) value prior speeds FAC up further", "fig5",
          (Better("oracle value (learned value's scale)", "discretized-50 (learned value)", matched_values=True),),
          f"{CPU}; policy discretized-50; the oracle against the learned progress value, the oracle calibrated "
          "to its span on each task (reports/oracles/matched/)"),
    Claim("FAC works with a success classifier's error rates (1.7% false positives, 9.9% false negatives)", "fig6",
          (Solves("classifier error rates (learned value)", 6),), f"{CPU}; {LEARNED}"),
    Claim("FAC works with a distilled success classifier: a limited drop from the ground truth, far above no "
          "success prior", "fig6",
          (Solves("shipped classifier (learned value)", 6),
           Better("shipped classifier (learned value)", "no success prior (learned value)", "final")),
          f"{CPU}; {LEARNED}; the shipped classifier (one 84x84 frame, 54.5k labelled frames; paper: 50k images)"),
    # the same claims as first measured, with the privileged goal-distance value
    Claim("FAC is robust to noisy priors (20% / 50% noise)", "fig5",
          (Solves("discretized-20", 5), Solves("discretized-50", 5)), f"{CPU}; {PRIVILEGED}", True),
    Claim("Better policy priors make FAC more sample-efficient", "fig5",
          (Better("expert", "discretized"), Better("discretized", "discretized-20"),
           Better("discretized-20", "discretized-50")), f"{CPU}; {PRIVILEGED}", True),
    Claim("A better (oracle) value prior speeds FAC up further", "fig5",
          (Better("oracle value", "discretized-50", matched_values=True),),
          f"{CPU}; reference: the oracle against the privileged goal-distance value", True),
    Claim("FAC works with a success classifier's error rates", "fig6",
          (Solves("classifier error rates (1.7% FP + 9.9% FN)", 6),), f"{CPU}; {PRIVILEGED}", True),
    Claim("FAC works with a distilled success classifier", "fig6",
          (Solves("shipped classifier", 6), Better("shipped classifier", "no success prior", "final")),
          f"{CPU}; the shipped classifier; {PRIVILEGED}", True),
)  # fmt: skip


def figure_results(folder: Path) -> tuple[pd.DataFrame | None, pd.DataFrame | None]:
    """A bench directory's results table (its current runs, finished or not) and the evaluations
    of the runs among them that reached their frames; None for either where there is none yet."""
    from priorzoo.bench.store import finished_rows
    from priorzoo.errors import UsageError
    from priorzoo.report.report import load_results

    try:
        table = load_results(folder)
    except UsageError:  # no results.csv
        return None, None
    try:
        return table, finished_rows(table, folder)
    except UsageError:  # no run finished yet
        return table, None


@dataclass(frozen=True)
class SuiteShape:
    """What a figure's suite runs once complete: how many tasks, and each variant's seeds per task."""

    tasks: int
    seeds: dict[str, int]

    def seeds_of(self, variant: str) -> int:
        """The seeds the suite runs of `variant` per task (a variant not in the suite: 0, none owed)."""
        return self.seeds.get(variant, 0)

    def short_of_seeds(self, variant: str, seeds_per_task: Iterable[int]) -> bool:
        """Whether a task of `variant`'s has fewer seeds than the suite runs."""
        return any(n < self.seeds_of(variant) for n in seeds_per_task)


def suite_shape(figure: str) -> SuiteShape | None:
    """What the shipped suite of that name runs (None: no such suite), at its largest scale."""
    from priorzoo.bench.suite import available_suites, load_suite

    if figure not in available_suites():
        return None
    suite = load_suite(figure)
    scales = suite.scales.values()
    seeds = {v.name: max(min(sc.seeds, v.seeds or sc.seeds) for sc in scales) for v in suite.variants}
    return SuiteShape(max(len(sc.tasks) for sc in scales), seeds)


def matching_preset(cfg: TrainConfig) -> str | None:
    """The preset of cfg's method (priorzoo/presets.toml) that gives exactly cfg's settings with
    cfg's priors, seed and cadence; None when no preset does (a variant set something itself)."""
    method = get_method(cfg.method)
    default = method.default_preset.get(cfg.obs)
    for name in sorted(method.presets, key=lambda n: n != default):  # of equal presets, the obs mode's default
        rebuilt = make_config(cfg.task, obs=cfg.obs, method=cfg.method, priors=tuple(cfg.priors.values()),
                              preset=name, seed=cfg.seed, frames=cfg.frames, layout=cfg.layout,
                              eval_every_frames=cfg.eval_every_frames, eval_episodes=cfg.eval_episodes,
                              checkpoint_every_frames=cfg.checkpoint_every_frames, video_every=cfg.video_every)  # fmt: skip
        if not rebuilt.differences(cfg):
            return name
    return None


def describe_settings(cfg: TrainConfig) -> str:
    """What a reader needs of a run's learning settings: reward weights, FAC's extensions, optimiser."""
    a = cfg.agent
    parts = [f"alpha {cfg.reward.alpha:g}" if cfg.reward.source == "priors" else "dense reward"]
    if get_method(cfg.method).takes_priors and getattr(a, "beta", 0) and cfg.priors["policy"].name != "none":
        parts.append(f"beta {a.beta:g}")
    extensions = [name for name, on in (("prior warm-up", getattr(a, "prior_warmup", False)),
                                        ("critic-gated prior actions", getattr(a, "prior_gate", False)),
                                        ("success imitation", getattr(a, "success_bc", 0)),
                                        ("q-norm", getattr(a, "q_norm", 0))) if on]  # fmt: skip
    if cfg.method != "drqv2-success" and cfg.reward.source == "priors":
        parts.append("+ " + ", ".join(extensions) if extensions else "the paper's mechanisms only")
    parts.append(f"lr {a.lr:g}, 1 update / {cfg.update_every_steps} step(s), batch {cfg.batch_size}")
    return ", ".join(parts)


def configuration_note(folder: Path, variants: list[str], results: pd.DataFrame | None) -> str:
    """The configuration of each compared variant in a figure's runs (its preset, or "no preset",
    and its settings), then where each preset was chosen; "" before any run of these variants.
    Read from a run of `results` (the figure's table), never from a directory it does not name:
    the runs of an older configuration of a variant stay on disk beside the current ones."""
    described: dict[str, list[str]] = {}  # description -> the variants it fits
    presets: dict[str, str] = {}  # "method.preset" -> where it comes from
    for variant in variants:
        rows = results[results.variant == variant] if results is not None else None
        if rows is None or rows.empty:
            continue
        run = rows.iloc[0]
        config = run_directory(folder, run.suite, run.task, variant, int(run.seed), run.run_id) / CONFIG
        cfg = TrainConfig.from_dict(json.loads(config.read_text()))
        preset = matching_preset(cfg)
        if preset is not None:
            presets[f"{cfg.method}.{preset}"] = get_method(cfg.method).presets[preset].get("about", "")
        name = f"preset `{cfg.method}.{preset}`" if preset else f"{cfg.method}, no preset"
        described.setdefault(f"{name} ({describe_settings(cfg)})", []).append(variant)
    parts = [f"{', '.join(vs)}: {text}" for text, vs in described.items()]
    return "; ".join(parts + [f"`{key}`: {about}" for key, about in presets.items() if about])


def claims_table(reports: Path, claims: tuple[Claim, ...] = CLAIMS) -> pd.DataFrame:
    """One row per claim: claim, figure, measured (one line per check), verdict, differs (the
    claim's setup, then the configuration of each method it compares), reference."""
    # per figure, read once: its results, their finished runs, its suite's shape, value spans
    figures: dict[str, tuple[pd.DataFrame | None, pd.DataFrame | None, SuiteShape | None, pd.DataFrame | None]] = {}
    rows = []
    for claim in claims:
        folder = Path(reports) / claim.figure
        if claim.figure not in figures:
            spans = value_spans(folder / VALUE_QUALITY) if (folder / VALUE_QUALITY).is_file() else None
            figures[claim.figure] = *figure_results(folder), suite_shape(claim.figure), spans
        results, table, suite, spans = figures[claim.figure]
        checks = [c.check(table, suite, spans) if table is not None else ("not run yet", "no finished run")
                  for c in claim.checks]  # fmt: skip
        verdict = min((v for v, _ in checks), key=VERDICTS.index)
        if verdict == "not run yet" and any(v != "not run yet" for v, _ in checks):
            verdict = "in progress"  # started: some of its checks have finished runs
        variants = list(dict.fromkeys(v for c in claim.checks for v in ((c.x, c.y) if isinstance(c, Better) else (c.x,))))
        note = configuration_note(folder, variants, results)
        rows.append(dict(claim=claim.text, figure=claim.figure, measured="; ".join(m for _, m in checks),
                         verdict=verdict, differs=claim.differs + (f". {note}" if note else ""),
                         reference=claim.reference))  # fmt: skip
    return pd.DataFrame(rows, columns=["claim", "figure", "measured", "verdict", "differs", "reference"])


def write_claims(reports: Path, out: Path, command: str) -> Path:
    """reports/claims.md (and claims.csv beside it) from the figures' committed runs."""
    from priorzoo.report.report import collect_meta

    table = claims_table(reports)
    meta = collect_meta(command)
    judged = table[~table.reference]
    counts = judged.verdict.value_counts()
    header = ["| claim | figure | measured (95% CIs) | verdict | differs from the paper |", "|---|---|---|---|---|"]
    lines = [
        "# The paper's claims at CPU scale",
        "",
        f"Rendered by `{command}` at commit `{meta['commit']}` on {meta['date']}, from the finished runs",
        f"under `{reports}/<figure>/` (a run still in progress does not count). How each check is",
        "measured and judged: `priorzoo/bench/claims.py`. "
        + ", ".join(f"{counts.get(v, 0)} {v}" for v in reversed(VERDICTS)) + ".",
        "",
        *header,
    ]
    def rows(t: pd.DataFrame) -> list[str]:
        return [f"| {r.claim} | [{r.figure}]({r.figure}/report/README.md) | {r.measured} | **{r.verdict}** "
                f"| {r.differs} |" for r in t.itertuples()]  # fmt: skip

    lines += rows(judged)
    lines += ["", "## Reference rows (not counted)", "",
              "The same claims in an earlier setup: FAC's `cpu` preset in the ablations, the privileged "
              "goal-distance value in Figs. 5 and 6.", "", *header, *rows(table[table.reference])]  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out.with_suffix(".csv"), lambda tmp: table.to_csv(tmp, index=False))
    return atomic_write(out, "\n".join(lines) + "\n")
