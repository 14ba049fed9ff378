"""Success-rate curves in the style of the paper's Figs. 2, 3, 5, 6, 7: one panel per task, the
seed-mean eval success rate over frames with a 95% bootstrap band, one colour per variant shared
by every panel, and dashed horizontal lines for priors evaluated on their own (in the colour of
the variant that trains with that prior, where one does). Matplotlib's Agg backend (no display
needed)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot; a report never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import FuncFormatter, MaxNLocator  # noqa: E402

from priorzoo.errors import UsageError  # noqa: E402
from priorzoo.report.stats import _order, curve_summary, validate_results  # noqa: E402

PRIOR_LINE_COLUMNS = ("task", "name", "success_rate")
# dark, desaturated colours and dash patterns: never confused with a variant's (solid) curve. 5
# colours and 6 dashes, cycled together: coprime lengths give 30 distinct (colour, dash) pairs
PRIOR_COLORS = ["#333333", "#8c564b", "#5a3d8a", "#7f7f7f", "#2f5f5f"]
PRIOR_DASHES = [(0, (5, 2.5)), (0, (2, 1.5)), (0, (6, 2, 1.5, 2)), (0, (1, 1.2)), (0, (8, 3)),
                (0, (3, 1.5, 1, 1.5, 1, 1.5))]  # fmt: skip
CURVE_WIDTH = 1.8  # points: every variant's curve
# where a curve runs on top of k others (several at 0.00 on a task no one solves), the k beneath
# are drawn wider there, by CURVE_WIDEN points per curve above (at most CURVE_WIDEST), so each
# colour shows at the edges; elsewhere every curve has the same width
CURVE_WIDEN = 1.5
CURVE_WIDEST = 3
COINCIDE = 0.01  # success rate: two curves closer than this at both ends of a segment coincide there


def format_frames(x: float, _pos: object = None) -> str:
    """Tick labels like the paper's: 0, 500, 20k, 100k, 1M, 1.5M."""
    x = float(x)
    a = abs(x)
    if a >= 1e6:
        return f"{x / 1e6:.3g}M"
    if a >= 1e3:
        return f"{x / 1e3:.3g}k"
    return f"{x:.0f}"


def variant_colors(variants: Sequence[str]) -> dict[str, tuple]:
    """One colour per variant, in order (tab10, tab20 beyond 10 variants)."""
    cmap = plt.get_cmap("tab10" if len(variants) <= 10 else "tab20")
    return {v: cmap(i % cmap.N) for i, v in enumerate(variants)}


def alone_name(policy: str) -> str:
    """The name of a policy prior's prior-alone line (`policy`: its spec without `policy=`)."""
    return f"alone: {policy}"


def prior_line_owners(results: pd.DataFrame, variants: Sequence[str]) -> dict[str, str]:
    """Prior-alone line -> the first of `variants` that trains with that policy prior (the results'
    `policy` column): the line takes that variant's colour, so each prior pairs with its curve."""
    if "policy" not in results.columns:
        return {}
    policy = results.drop_duplicates("variant").set_index("variant")["policy"]
    owners: dict[str, str] = {}
    for v in variants:
        owners.setdefault(alone_name(str(policy[v])), v)
    return owners


def prior_line_styles(names: Sequence[str]) -> dict[str, tuple[str, tuple]]:
    """(colour, dash) per prior-alone line, in order; distinct for the first 30 names, so every
    prior of a figure (Fig. 5 draws one per policy prior) has its own legend entry."""
    return {n: (PRIOR_COLORS[i % len(PRIOR_COLORS)], PRIOR_DASHES[i % len(PRIOR_DASHES)]) for i, n in enumerate(names)}


def validate_prior_lines(prior_lines: pd.DataFrame | None) -> pd.DataFrame | None:
    """A clean copy of the prior-alone table (task, name, success_rate[, suite]) or None."""
    if prior_lines is None:
        return None
    missing = [c for c in PRIOR_LINE_COLUMNS if c not in prior_lines.columns]
    if missing:
        raise UsageError(f"prior-lines table lacks column(s) {', '.join(missing)}; "
                         f"required: {', '.join(PRIOR_LINE_COLUMNS)}")  # fmt: skip
    pl = prior_lines.dropna(subset=list(PRIOR_LINE_COLUMNS)).copy()
    pl["task"], pl["name"] = pl["task"].astype(str), pl["name"].astype(str)
    pl["success_rate"] = pd.to_numeric(pl["success_rate"], errors="coerce")
    return pl.dropna(subset=["success_rate"])


def _grid(n: int, ncols: int | None) -> tuple[int, int]:
    ncols = ncols or (n if n <= 4 else 4 if n != 6 and n != 9 else 3)
    ncols = max(1, min(ncols, n))
    return math.ceil(n / ncols), ncols


def plot_curves(results: pd.DataFrame, prior_lines: pd.DataFrame | None = None, *,
                curves: pd.DataFrame | None = None, variant_order: Sequence[str] | None = None,
                colors: dict[str, object] | None = None, ncols: int | None = None, title: str | None = None, seed: int = 0,
                panel_size: tuple[float, float] = (3.4, 2.6)) -> Figure:  # fmt: skip
    """The success-rate figure. One panel per task (per (suite, task) when the table holds several
    suites), legend below the grid. `curves` (from `stats.curve_summary`) is computed when not
    given. `prior_lines`: task, name, success_rate (optionally suite) -> one dashed line per row.
    Variants are drawn in `variant_order` (default: first appearance in the table), coloured by
    `colors` (variant -> matplotlib colour; default `variant_colors` of that order)."""
    df = validate_results(results)
    curves = curve_summary(df, seed=seed) if curves is None else curves
    pl = validate_prior_lines(prior_lines)
    suites = _order(df["suite"])
    multi = len(suites) > 1
    panels = list(dict.fromkeys(zip(df["suite"], df["task"])))
    variants = list(variant_order or [])
    variants += [v for v in _order(df["variant"]) if v not in variants]
    variants = [v for v in variants if v in set(df["variant"])]
    colors = {**variant_colors(variants), **(colors or {})}
    prior_names = _order(pl["name"]) if pl is not None and len(pl) else []
    owners = prior_line_owners(df, variants)
    prior_style = {n: (colors[owners[n]] if n in owners else color, dash)
                   for n, (color, dash) in prior_line_styles(prior_names).items()}  # fmt: skip

    nrows, nc = _grid(len(panels), ncols)
    fig, axes = plt.subplots(nrows, nc, figsize=(max(panel_size[0] * nc, 5.5), panel_size[1] * nrows + 0.9),
                             squeeze=False, sharey=True, layout="constrained")  # fmt: skip
    used_variants, used_priors = [], []
    for i, (suite, task) in enumerate(panels):
        ax = axes[i // nc][i % nc]
        sel = curves[(curves["suite"] == suite) & (curves["task"] == task)]
        xmax = 0
        above: list[pd.Series] = []  # the curves drawn so far (on top of this one): mean by frame
        for v in variants:
            c = sel[sel["variant"] == v]
            if c.empty:
                continue
            x = c["frame"].to_numpy()
            xmax = max(xmax, x.max())
            z = 3 + len(variants) - variants.index(v)  # the first variant on top
            ax.fill_between(x, c["ci_low"], c["ci_high"], color=colors[v], alpha=0.18, linewidth=0, zorder=z - 0.5)
            ax.plot(x, c["mean"], color=colors[v], linewidth=CURVE_WIDTH, zorder=z,
                    marker="o" if len(x) <= 25 else None, markersize=1.3 * CURVE_WIDTH)  # fmt: skip
            mean = pd.Series(c["mean"].to_numpy(), index=x)
            wide = coinciding_segments(mean, above)
            if wide:
                segments, depth = zip(*wide)
                ax.add_collection(LineCollection(
                    segments, linewidths=[CURVE_WIDTH + CURVE_WIDEN * min(k, CURVE_WIDEST) for k in depth],
                    colors=[colors[v]], capstyle="round", zorder=z - 0.25, gid=v))  # fmt: skip
            above.append(mean)
            if v not in used_variants:
                used_variants.append(v)
        if pl is not None:
            lines = pl[pl["task"] == task]
            if "suite" in lines.columns:
                lines = lines[lines["suite"].isna() | (lines["suite"].astype(str) == suite)]
            for _, row in lines.iterrows():
                color, dash = prior_style[row["name"]]
                ax.axhline(row["success_rate"], color=color, linestyle=dash, linewidth=1.3, zorder=2)
                if row["name"] not in used_priors:
                    used_priors.append(row["name"])
        ax.set_title(f"{suite}: {task}" if multi else task, fontsize=10)
        ax.set_ylim(-0.04, 1.04)
        ax.set_yticks([0, 0.25, 0.5, 0.75, 1.0])
        ax.set_xlim(0, xmax if xmax > 0 else 1)
        ax.xaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10], integer=True))
        ax.xaxis.set_major_formatter(FuncFormatter(format_frames))
        ax.tick_params(labelsize=8)
        ax.grid(True, alpha=0.3, linewidth=0.6)
        ax.spines[["top", "right"]].set_visible(False)
        below = i + nc
        if below >= len(panels):  # bottom panel of its column
            ax.set_xlabel("frames", fontsize=9)
        if i % nc == 0:
            ax.set_ylabel("eval success rate", fontsize=9)
    for j in range(len(panels), nrows * nc):
        axes[j // nc][j % nc].set_visible(False)

    groups = [[(Line2D([], [], color=colors[v], linewidth=2.2), v) for v in used_variants],
              [(Line2D([], [], color=prior_style[n][0], linestyle=prior_style[n][1], linewidth=1.5), n)
               for n in used_priors]]  # fmt: skip
    if used_variants:  # the band's entry ends the last row
        (groups[1] if used_priors else groups[0]).append(
            (Patch(facecolor="0.5", alpha=0.25, linewidth=0), "95% bootstrap CI over seeds"))
    longest = max((len(lab) for g in groups for _, lab in g), default=10)
    col_width = 0.75 + 0.068 * longest  # inches: handle + gap + text at 9 pt
    handles, labels, legend_cols = _legend_rows(groups, max_cols=max(1, int(fig.get_figwidth() / col_width)))
    if handles:  # room for the legend's rows below the panels
        fig.set_figheight(panel_size[1] * nrows + 0.55 + 0.21 * (len(handles) // legend_cols))
        fig.legend(handles, labels, loc="outside lower center", ncol=legend_cols, frameon=False, fontsize=9,
                   handlelength=3.2, columnspacing=1.8)  # fmt: skip
    n_seeds = curves.groupby(["suite", "task", "variant"])["n_seeds"].max() if len(curves) else pd.Series(dtype=int)
    seeds_txt = ""
    if len(n_seeds):
        lo, hi = int(n_seeds.min()), int(n_seeds.max())
        seeds_txt = (f"mean over {lo} seed{'s' * (lo != 1)}" if lo == hi else f"mean over {lo}-{hi} seeds")
    head = title or (suites[0] if not multi else None)
    if head or seeds_txt:
        fig.suptitle(" \u00b7 ".join(t for t in (head, seeds_txt) if t), fontsize=11)
    return fig


def coinciding_segments(mean: pd.Series, above: Sequence[pd.Series]) -> list[tuple[list, int]]:
    """The segments of one curve (`mean`: success by frame) that run under curves drawn above it
    (within COINCIDE at both ends), each as ([(x0, y0), (x1, y1)], how many curves it runs under)."""
    out, points = [], list(mean.items())
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        k = sum(x0 in a.index and x1 in a.index and abs(a[x0] - y0) < COINCIDE and abs(a[x1] - y1) < COINCIDE
                for a in above)  # fmt: skip
        if k:
            out.append(([(x0, y0), (x1, y1)], k))
    return out


def _legend_rows(groups: list[list[tuple]], max_cols: int) -> tuple[list, list[str], int]:
    """Lay legend entries out row by row (matplotlib fills a legend column by column): each group
    (variants, prior lines) starts a new row, rows are at most `max_cols` wide, blanks pad."""
    groups = [g for g in groups if g]
    if not groups:
        return [], [], 1
    ncol = max(1, min(max_cols, max(len(g) for g in groups)))
    rows = [g[i:i + ncol] for g in groups for i in range(0, len(g), ncol)]
    blank = (Line2D([], [], alpha=0), "")
    rows = [r + [blank] * (ncol - len(r)) for r in rows]
    entries = [rows[r][c] for c in range(ncol) for r in range(len(rows))]
    return [h for h, _ in entries], [lab for _, lab in entries], ncol


def save_figure(fig: Figure, stem: Path | str, dpi: int = 150) -> tuple[Path, Path]:
    """Write STEM.png (dpi) and STEM.pdf; returns both paths. Closes the figure."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    png, pdf = stem.with_suffix(".png"), stem.with_suffix(".pdf")
    fig.savefig(png, dpi=dpi)
    fig.savefig(pdf)
    plt.close(fig)
    return png, pdf


__all__ = ["alone_name", "format_frames", "variant_colors", "validate_prior_lines", "plot_curves", "save_figure"]
