"""Synthetic results tables with known structure, for tests and for previewing the report."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from priorzoo.report.stats import REQUIRED_COLUMNS


def synthetic_results(tasks: Sequence[str] = ("drawer-open", "door-open", "bin-picking"),
                      variants: Sequence[str] = ("FAC", "FAC (no value)", "DrQ-v2 (success only)"),
                      seeds: Sequence[int] = (1, 2, 3), frames: int = 200_000, eval_every: int = 10_000,
                      suite: str = "demo", episodes: int = 20, seed: int = 0) -> pd.DataFrame:  # fmt: skip
    """Logistic learning curves (later and lower for later variants and tasks), success rates
    quantised to 1/episodes, with every column the real table has."""
    rng = np.random.default_rng(seed)
    grid = np.arange(0, frames + 1, eval_every)
    rows = []
    for ti, task in enumerate(tasks):
        for vi, variant in enumerate(variants):
            mid = frames * (0.15 + 0.12 * vi + 0.1 * ti)
            top = max(0.0, 1.0 - 0.3 * vi * (ti + 1) / len(tasks))
            for s in seeds:
                shift = rng.normal(0, 0.05 * frames)
                p = top / (1 + np.exp(-(grid - mid - shift) / (0.04 * frames)))
                sr = rng.binomial(episodes, np.clip(p, 0, 1)) / episodes
                for f, v in zip(grid, sr):
                    rows.append(dict(suite=suite, task=task, variant=variant, seed=int(s), frame=int(f),
                                     success_rate=float(v), **{"return": float(v * 100)}, wall_time=float(f) / 300,
                                     obs="state", method="fac" if "DrQ" not in variant else "drqv2-success",
                                     policy="none" if "DrQ" in variant else "discretized", value="goal-distance",
                                     success="env", run_id=f"{task}-{vi}-{s}", sources="{}"))  # fmt: skip
    df = pd.DataFrame(rows)
    assert all(c in df.columns for c in REQUIRED_COLUMNS)
    return df


def synthetic_prior_lines(tasks: Sequence[str] = ("drawer-open", "door-open", "bin-picking")) -> pd.DataFrame:
    """Two prior-alone lines per task."""
    rows = []
    for i, t in enumerate(tasks):
        rows.append(dict(task=t, name="policy prior alone: discretized", success_rate=[0.45, 0.95, 0.05, 0.6][i % 4]))
        rows.append(dict(task=t, name="policy prior alone: discretized-50", success_rate=[0.1, 0.3, 0.0, 0.2][i % 4]))
    return pd.DataFrame(rows)
