"""Statistics over the tidy results table: pure functions, deterministic under a seed.

The results table has one row per evaluation: suite, task, variant, seed, frame, success_rate
(0..1, the fraction of eval episodes that succeed), plus descriptive columns (return, wall_time,
obs, method, policy, value, success, run_id, sources). A *run* is one (suite, task, variant, seed).

What is computed here:

* `curve_summary`: the mean success over seeds per (suite, task, variant, frame), with a
  percentile-bootstrap 95% band (seeds resampled with replacement).
* `final_scores` / `mean_scores`: one number per run, its last evaluation's success or its mean
  success over the evaluations (the area under its curve: sample efficiency).
* `frames_to_threshold`: the first frame at which that seed-mean curve reaches a threshold
  (1.0 and 0.9 by default); `<NA>` (shown as "not reached") otherwise.
* `aggregate_metrics`: IQM and mean across tasks of the final success of every run, with
  stratified-bootstrap 95% CIs (runs resampled within each task independently).
* `improvement_table`: the probability of improvement P(X > Y) for every ordered pair of variants,
  with a stratified-bootstrap CI.

These follow rliable (Agarwal et al., 2021, "Deep RL at the Edge of the Statistical Precipice")
but are implemented with numpy/scipy here: `pip install rliable` (1.2.0) installs, but its
dependency `arch` (7.2.0) fails at import time under pandas 3.x (`deprecate_kwarg() missing 1
required positional argument`), so rliable was not usable in this environment. The definitions
match rliable's: IQM is `scipy.stats.trim_mean(scores, 0.25)` over all runs of all tasks pooled;
the probability of improvement is, per task, the Mann-Whitney statistic
P(x > y) + 0.5 P(x == y) over all pairs of runs, averaged over tasks; the CIs are percentile
intervals of a stratified bootstrap (the runs of each task resampled separately, and for P(X > Y)
the runs of X and of Y resampled independently).

Curve alignment: all seeds of a (task, variant) are expected to share their eval frames. With
`align="common"` (the default) the curve keeps only the frames present in every seed, so a seed
that is still running (fewer points) truncates the curve to its last frame rather than letting the
mean silently change composition. With `align="interpolate"` every seed is linearly interpolated
onto the union of the seeds' frames inside the range all seeds cover (for eval frames that differ
slightly between seeds). Duplicate rows for the same run and frame (a re-evaluated resume) keep
the last one.

Thresholds are compared with a tolerance of 1e-9 (the mean of three 0.9s is not exactly 0.9 in
floating point).

Randomness: every bootstrap draws from `numpy.random.default_rng([seed, crc32(group key)])`, so
a group's CI depends only on its own data and the seed, not on which other groups are present.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import pandas as pd
from scipy import stats as sps

from priorzoo.errors import UsageError

REQUIRED_COLUMNS = ("suite", "task", "variant", "seed", "frame", "success_rate")
RUN_KEY = ["suite", "task", "variant", "seed"]
CURVE_KEY = ["suite", "task", "variant"]
THRESHOLDS = (1.0, 0.9)
TOL = 1e-9
# A task counts as solved at the first eval where the seed-mean success reaches SOLVED, is at
# SOLVED again at the next eval and stays at or above HOLD at every later one: 100% reached only
# at a run's last evaluation, with nothing after it to hold, is not solved.
SOLVED, HOLD = 1.0, 0.9
SOLVED_RULE = f"the first eval at {SOLVED:.0%} that is at {SOLVED:.0%} again at the next eval and never below {HOLD:.0%} after"


def threshold_column(threshold: float) -> str:
    """Column name of `frames_to_threshold` for one threshold: 'frames_to_1.0', 'frames_to_0.9'."""
    return f"frames_to_{threshold:g}" if threshold != 1 else "frames_to_1.0"


# --------------------------------------------------------------------------- input validation


def validate_results(results: pd.DataFrame) -> pd.DataFrame:
    """A clean copy of the results table: required columns present, typed, no NaN, success in
    [0, 1], one row per (run, frame) (the last duplicate kept), sorted by run and frame.
    Raises `UsageError` (one line) otherwise."""
    if not isinstance(results, pd.DataFrame):
        raise UsageError(f"results must be a pandas DataFrame, got {type(results).__name__}")
    missing = [c for c in REQUIRED_COLUMNS if c not in results.columns]
    if missing:
        raise UsageError(f"results table lacks required column(s) {', '.join(missing)}; "
                         f"required: {', '.join(REQUIRED_COLUMNS)}")  # fmt: skip
    if results.empty:
        raise UsageError("results table has no rows")
    df = results.copy()
    bad = [c for c in REQUIRED_COLUMNS if df[c].isna().any()]
    if bad:
        raise UsageError(f"results table has empty values in column(s) {', '.join(bad)}")
    for c in ("suite", "task", "variant"):
        df[c] = df[c].astype(str)
    for c in ("seed", "frame", "success_rate"):
        try:
            df[c] = pd.to_numeric(df[c])
        except (ValueError, TypeError):
            raise UsageError(f"results column '{c}' must be numeric") from None
    df["frame"] = df["frame"].astype(np.int64)
    df["seed"] = df["seed"].astype(np.int64)
    df["success_rate"] = df["success_rate"].astype(float)
    sr = df["success_rate"]
    if ((sr < -TOL) | (sr > 1 + TOL)).any():
        raise UsageError(f"success_rate must lie in [0, 1]; found {sr.min():g}..{sr.max():g}")
    df = df.drop_duplicates(RUN_KEY + ["frame"], keep="last").reset_index(drop=True)
    # sort runs by frame but keep suites, tasks and variants in their order of first appearance
    rank = {c: df[c].map({v: i for i, v in enumerate(_order(df[c]))}) for c in ("suite", "task", "variant")}
    order = pd.DataFrame({**{f"_{c}": r for c, r in rank.items()}, "_seed": df["seed"], "_frame": df["frame"]})
    return df.loc[order.sort_values(list(order.columns), kind="stable").index].reset_index(drop=True)


def _rng(seed: int, *key: object) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32("\x1f".join(map(str, key)).encode())])


def _order(values: pd.Series) -> list[str]:
    """Unique values in order of first appearance."""
    return list(dict.fromkeys(values.tolist()))


# --------------------------------------------------------------------------- curves over seeds


def aligned_runs(results: pd.DataFrame, align: str = "common") -> Iterator[tuple[tuple[str, str, str], np.ndarray, np.ndarray, np.ndarray]]:
    """For every (suite, task, variant): (key, seeds, frames, success matrix of shape
    (n_seeds, n_frames)), the seeds aligned on frames as described in the module docstring."""
    if align not in ("common", "interpolate"):
        raise UsageError(f"unknown align '{align}'; accepted: common, interpolate")
    df = validate_results(results)
    for key, g in df.groupby(CURVE_KEY, sort=False):
        per_seed = {s: (sg["frame"].to_numpy(), sg["success_rate"].to_numpy()) for s, sg in g.groupby("seed")}
        seeds = np.array(sorted(per_seed))
        if align == "common":
            frames = sorted(set.intersection(*(set(f.tolist()) for f, _ in per_seed.values())))
            frames = np.array(frames, dtype=np.int64)
            mat = np.stack([pd.Series(v, index=f).loc[frames].to_numpy() for f, v in (per_seed[s] for s in seeds)])
        else:
            lo = max(f.min() for f, _ in per_seed.values())
            hi = min(f.max() for f, _ in per_seed.values())
            frames = np.unique(np.concatenate([f[(f >= lo) & (f <= hi)] for f, _ in per_seed.values()]))
            mat = np.stack([np.interp(frames, *per_seed[s]) for s in seeds])
        yield tuple(key), seeds, frames, mat.reshape(len(seeds), len(frames))


def bootstrap_mean_ci(values: np.ndarray, *, n_boot: int = 2000, ci: float = 0.95,
                      rng: np.random.Generator | int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Mean over axis 0 (seeds) and its percentile-bootstrap CI (rows resampled with replacement).
    `values`: (n, ...) array. Returns (mean, low, high), each of shape values.shape[1:]."""
    values = np.asarray(values, dtype=float)
    if values.ndim == 0 or len(values) == 0:
        raise ValueError("bootstrap_mean_ci needs at least one row")
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    n = len(values)
    mean = values.mean(axis=0)
    if n == 1:
        return mean, mean.copy(), mean.copy()
    idx = rng.integers(0, n, size=(n_boot, n))
    boots = values[idx].mean(axis=1)  # (n_boot, ...)
    a = (1 - ci) / 2 * 100
    low, high = np.percentile(boots, [a, 100 - a], axis=0)
    # percentile intervals of a resampled mean always contain the sample mean up to rounding
    return mean, np.minimum(low, mean), np.maximum(high, mean)


def curve_summary(results: pd.DataFrame, *, n_boot: int = 2000, ci: float = 0.95, seed: int = 0,
                  align: str = "common") -> pd.DataFrame:  # fmt: skip
    """One row per (suite, task, variant, frame): mean success over seeds, ci_low, ci_high
    (percentile bootstrap over seeds), n_seeds."""
    rows = []
    for key, seeds, frames, mat in aligned_runs(results, align):
        mean, low, high = bootstrap_mean_ci(mat, n_boot=n_boot, ci=ci, rng=_rng(seed, "curve", *key))
        for i, f in enumerate(frames):
            rows.append((*key, int(f), float(mean[i]), float(low[i]), float(high[i]), len(seeds)))
    return pd.DataFrame(rows, columns=CURVE_KEY + ["frame", "mean", "ci_low", "ci_high", "n_seeds"])


def frames_to_threshold(results: pd.DataFrame, thresholds: Sequence[float] = THRESHOLDS, *,
                        align: str = "common") -> pd.DataFrame:  # fmt: skip
    """Per (suite, task, variant): the first eval frame at which the seed-mean success is >= each
    threshold (nullable Int64; <NA> = not reached), `solved_at` (the first frame of SOLVED_RULE), plus n_seeds, last_frame (the last frame of the aligned curve)
    and final_mean (the seed-mean success at it)."""
    rows = []
    for key, seeds, frames, mat in aligned_runs(results, align):
        mean = mat.mean(axis=0)
        row = dict(zip(CURVE_KEY, key), n_seeds=len(seeds),
                   last_frame=int(frames[-1]) if len(frames) else pd.NA,
                   final_mean=float(mean[-1]) if len(frames) else np.nan)  # fmt: skip
        for t in thresholds:
            hit = np.flatnonzero(mean >= t - TOL)
            row[threshold_column(t)] = int(frames[hit[0]]) if len(hit) else pd.NA
        holds = np.minimum.accumulate(mean[::-1])[::-1] >= HOLD - TOL  # at or above HOLD from here on
        held = np.append(mean[1:] >= SOLVED - TOL, False)  # the next eval is at SOLVED too (none after the last)
        hit = np.flatnonzero((mean >= SOLVED - TOL) & held & holds)
        row["solved_at"] = int(frames[hit[0]]) if len(hit) else pd.NA
        rows.append(row)
    columns = [threshold_column(t) for t in thresholds] + ["solved_at"]
    out = pd.DataFrame(rows, columns=CURVE_KEY + ["n_seeds", "last_frame", "final_mean"] + columns)
    for col in columns:
        out[col] = out[col].astype("Int64")
    out["last_frame"] = out["last_frame"].astype("Int64")
    return out


# --------------------------------------------------------------------------- final scores


def final_scores(results: pd.DataFrame, *, frame: int | None = None) -> pd.DataFrame:
    """One row per run: its success at its last eval frame (or, with `frame`, at the last eval at
    or before `frame`; runs with no eval by then are dropped). Columns: suite, task, variant, seed,
    frame, success_rate."""
    df = validate_results(results)
    if frame is not None:
        df = df[df["frame"] <= frame]
    last = df.groupby(RUN_KEY, sort=False).tail(1)
    return last[RUN_KEY + ["frame", "success_rate"]].reset_index(drop=True)


def mean_scores(results: pd.DataFrame, *, frame: int | None = None) -> pd.DataFrame:
    """One row per run: its mean success over its evaluations (those at or before `frame`), i.e.
    the area under its success curve on the evaluation grid: the sample efficiency a single
    number can compare. Columns as `final_scores` (frame: the run's last evaluation counted)."""
    df = validate_results(results)
    if frame is not None:
        df = df[df["frame"] <= frame]
    runs = df.groupby(RUN_KEY, sort=False).agg(frame=("frame", "max"), success_rate=("success_rate", "mean"))
    return runs.reset_index()[RUN_KEY + ["frame", "success_rate"]]


def scores_by_task(final: pd.DataFrame, suite: str | None = None) -> dict[str, dict[str, np.ndarray]]:
    """{variant: {task: array of final success over runs}} (of one suite, if given), variants and
    tasks in order of first appearance."""
    if suite is not None:
        final = final[final["suite"] == suite]
    out: dict[str, dict[str, np.ndarray]] = {}
    for v in _order(final["variant"]):
        fv = final[final["variant"] == v]
        out[v] = {t: fv.loc[fv["task"] == t, "success_rate"].to_numpy(float) for t in _order(fv["task"])}
    return out


# --------------------------------------------------------------------------- aggregate metrics


def iqm(scores: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50% (scipy.stats.trim_mean with 0.25 cut at
    each end, as rliable). int(0.25 * n) values are dropped from each end."""
    return sps.trim_mean(np.asarray(scores, dtype=float), proportiontocut=0.25, axis=axis)


def mean_score(scores: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    return np.mean(np.asarray(scores, dtype=float), axis=axis)


METRICS: dict[str, Callable] = {"iqm": iqm, "mean": mean_score}


def stratified_bootstrap_ci(task_scores: Sequence[np.ndarray], metric: Callable = iqm, *, n_boot: int = 10_000,
                            ci: float = 0.95, rng: np.random.Generator | int = 0) -> tuple[float, float, float]:  # fmt: skip
    """Point estimate of `metric` over all runs of all tasks pooled and its percentile CI under a
    stratified bootstrap: each task's runs resampled with replacement independently.
    `metric(array, axis=1)` must reduce a (n_boot, n_runs) array row-wise."""
    task_scores = [np.asarray(s, dtype=float).ravel() for s in task_scores if len(s)]
    if not task_scores:
        raise ValueError("no scores")
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    point = float(metric(np.concatenate(task_scores)))
    boots = np.concatenate([s[rng.integers(0, len(s), size=(n_boot, len(s)))] for s in task_scores], axis=1)
    vals = metric(boots, axis=1)
    a = (1 - ci) / 2 * 100
    low, high = np.percentile(vals, [a, 100 - a])
    return point, float(min(low, point)), float(max(high, point))


def aggregate_metrics(results: pd.DataFrame, *, frame: int | None = None, n_boot: int = 10_000, ci: float = 0.95,
                      seed: int = 0) -> pd.DataFrame:  # fmt: skip
    """Per (suite, variant): IQM and mean of the final success of every run across the variant's
    tasks, with stratified-bootstrap CIs. Columns: suite, variant, n_tasks, n_runs, iqm, iqm_low,
    iqm_high, mean, mean_low, mean_high."""
    final = final_scores(results, frame=frame)
    rows = []
    for suite in _order(final["suite"]):
        for variant, by_task in scores_by_task(final, suite).items():
            row = dict(suite=suite, variant=variant, n_tasks=len(by_task), n_runs=sum(map(len, by_task.values())))
            for name, fn in METRICS.items():
                p, lo, hi = stratified_bootstrap_ci(list(by_task.values()), fn, n_boot=n_boot, ci=ci,
                                                    rng=_rng(seed, name, suite, variant))  # fmt: skip
                row.update({name: p, f"{name}_low": lo, f"{name}_high": hi})
            rows.append(row)
    cols = ["suite", "variant", "n_tasks", "n_runs"] + [f"{m}{s}" for m in METRICS for s in ("", "_low", "_high")]
    return pd.DataFrame(rows, columns=cols)


# --------------------------------------------------------------------------- probability of improvement


def _poi_task(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(x > y) + 0.5 P(x == y) over all pairs, along the last axis (batched: (..., m), (..., n))."""
    gt = (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
    eq = (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
    return gt + 0.5 * eq


def probability_of_improvement(x_by_task: dict[str, np.ndarray], y_by_task: dict[str, np.ndarray]) -> float:
    """P(X > Y): per task the probability that a random run of X scores higher than a random run
    of Y (ties count half), averaged over the tasks both have."""
    tasks = [t for t in x_by_task if t in y_by_task and len(x_by_task[t]) and len(y_by_task[t])]
    if not tasks:
        raise ValueError("no task in common")
    return float(np.mean([_poi_task(np.asarray(x_by_task[t], float), np.asarray(y_by_task[t], float)) for t in tasks]))


def probability_of_improvement_ci(x_by_task: dict[str, np.ndarray], y_by_task: dict[str, np.ndarray], *,
                                  n_boot: int = 10_000, ci: float = 0.95,
                                  rng: np.random.Generator | int = 0) -> tuple[float, float, float]:  # fmt: skip
    """(P(X > Y), low, high): the CI from a stratified bootstrap resampling the runs of X and of Y
    independently within each task (rliable's StratifiedIndependentBootstrap)."""
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    point = probability_of_improvement(x_by_task, y_by_task)
    tasks = [t for t in x_by_task if t in y_by_task and len(x_by_task[t]) and len(y_by_task[t])]
    acc = np.zeros(n_boot)
    for t in tasks:
        x, y = np.asarray(x_by_task[t], float), np.asarray(y_by_task[t], float)
        xb = x[rng.integers(0, len(x), size=(n_boot, len(x)))]
        yb = y[rng.integers(0, len(y), size=(n_boot, len(y)))]
        acc += _poi_task(xb, yb)
    vals = acc / len(tasks)
    a = (1 - ci) / 2 * 100
    low, high = np.percentile(vals, [a, 100 - a])
    return point, float(min(low, point)), float(max(high, point))


def improvement_table(results: pd.DataFrame, *, frame: int | None = None, n_boot: int = 10_000, ci: float = 0.95,
                      seed: int = 0) -> pd.DataFrame:  # fmt: skip
    """P(X > Y) with CI for every ordered pair of distinct variants of each suite, on the tasks both
    ran. Columns: suite, x, y, n_tasks, p, ci_low, ci_high. Empty when no suite has two variants."""
    final = final_scores(results, frame=frame)
    rows = []
    for suite in _order(final["suite"]):
        by_variant = scores_by_task(final, suite)
        for x in by_variant:
            for y in by_variant:
                if x == y:
                    continue
                common = [t for t in by_variant[x] if t in by_variant[y]]
                if not common:
                    continue
                p, lo, hi = probability_of_improvement_ci(by_variant[x], by_variant[y], n_boot=n_boot, ci=ci,
                                                          rng=_rng(seed, "poi", suite, x, y))  # fmt: skip
                rows.append(dict(suite=suite, x=x, y=y, n_tasks=len(common), p=p, ci_low=lo, ci_high=hi))
    return pd.DataFrame(rows, columns=["suite", "x", "y", "n_tasks", "p", "ci_low", "ci_high"])
