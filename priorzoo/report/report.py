"""The benchmark report: figures, tables and a Markdown README written from the tidy results table.

    write_report(results, out_dir, prior_lines=None, meta=None) -> out_dir/README.md

writes, into `out_dir`:

    curves.png / curves.pdf              success-rate curves (plus curves-<suite>.png/.pdf per suite
                                         when the table holds several suites, and
                                         curves-<figure>.png/.pdf per figure of `figures`)
    frames_to_threshold.md / .csv        first frame the seed-mean success reaches 100% and 90%
    final_success.md / .csv              per task and variant: final success, mean over seeds + CI
    aggregates.md / .csv                 IQM and mean across tasks of the final success, with CIs
    improvement.md / .csv                probability of improvement P(X > Y) for every pair
    stills/*.png                         with `filmed` run directories: frames of the first and
                                         last evaluation videos of one seed per task and variant
    README.md                            the report: provenance, the figure, every table
    index.html                           the same report as a web page, the videos playing inline

Everything is a pure function of the inputs and `seed`: the same table gives the same files.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import posixpath
import re
import subprocess
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from priorzoo.checks import writable_dir
from priorzoo.errors import UsageError
from priorzoo.machine import usable_cpus
from priorzoo.paths import SOURCE_ROOT
from priorzoo.report.figures import plot_curves, prior_line_owners, save_figure, validate_prior_lines, variant_colors
from priorzoo.report.stats import (
    CURVE_KEY,
    REQUIRED_COLUMNS,
    SOLVED_RULE,
    THRESHOLDS,
    _order,
    _rng,
    aggregate_metrics,
    bootstrap_mean_ci,
    curve_summary,
    final_scores,
    frames_to_threshold,
    improvement_table,
    threshold_column,
    validate_results,
)
from priorzoo.report.sweep import plot_sweep, shared_tasks, sweep_table
from priorzoo.report.videos import run_videos, still

NOT_REACHED = "not reached"
META_ORDER = ("command", "commit", "hardware", "date", "scale")


# --------------------------------------------------------------------------- loading


def load_results(path: Path | str) -> pd.DataFrame:
    """The results table from a CSV file or from a directory holding results.csv (validated:
    required columns present, typed, one row per run and frame). Raises `UsageError`."""
    path = Path(path)
    file = path / "results.csv" if path.is_dir() else path
    if not file.is_file():
        where = f"no results.csv in directory '{path}'" if path.is_dir() else f"no results file '{path}'"
        raise UsageError(f"{where} (expected a results CSV or a directory containing results.csv)")
    try:
        df = pd.read_csv(file)
    except pd.errors.EmptyDataError:
        raise UsageError(f"results file '{file}' is empty") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as e:
        raise UsageError(f"results file '{file}' is not a readable CSV: {str(e).splitlines()[0]}") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise UsageError(f"results file '{file}' lacks required column(s) {', '.join(missing)}; "
                         f"required: {', '.join(REQUIRED_COLUMNS)}")  # fmt: skip
    if df.empty:
        raise UsageError(f"results file '{file}' has no rows (no evaluation finished yet?)")
    return validate_results(df)


# --------------------------------------------------------------------------- provenance


def _git(*args: str) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=SOURCE_ROOT, capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def code_commit() -> str:
    """git HEAD of this checkout, '-dirty' when tracked files outside reports/ differ from it.
    reports/ holds the committed results, which every bench and render rewrites: they say
    nothing about the code that ran."""
    head = _git("rev-parse", "HEAD")
    if head is None:
        return "unknown (not a git checkout)"
    changed = _git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)reports")
    return head + ("-dirty" if changed else "")


def collect_meta(command: str) -> dict:
    """Provenance for the report: command, commit (see `code_commit`), hardware (CPU model and
    cores, GPU if torch sees one), date (UTC), python, torch, numpy and platform."""
    commit = code_commit()
    hardware = f"CPU: {_cpu_model()}, {usable_cpus()} cores available ({os.cpu_count()} online)"
    torch_version = "not installed"
    try:
        import torch

        torch_version = torch.__version__
        if torch.cuda.is_available():
            n = torch.cuda.device_count()
            names = sorted({torch.cuda.get_device_name(i) for i in range(n)})
            hardware += f"; GPU: {n} x {', '.join(names)}"
        else:
            hardware += "; GPU: none"
    except Exception:  # noqa: BLE001 - a broken torch must not stop a report
        hardware += "; GPU: unknown (torch not importable)"
    return {"command": command, "commit": commit, "hardware": hardware,
            "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "python": platform.python_version(), "torch": torch_version, "numpy": np.__version__,
            "platform": platform.platform()}  # fmt: skip


# --------------------------------------------------------------------------- formatting


def frames_label(x: object) -> str:
    """Exact, short frame counts: 20k, 1M, 1.25M; 12,345 when not a round number."""
    if x is None or x is pd.NA or (isinstance(x, float) and np.isnan(x)):
        return NOT_REACHED
    x = int(x)
    if x >= 1_000_000 and x % 10_000 == 0:
        return f"{x / 1e6:g}M"
    if x >= 1000 and x % 1000 == 0:
        return f"{x // 1000}k"
    return f"{x:,}"


def _ci(p: float, lo: float, hi: float) -> str:
    return f"{p:.2f} [{lo:.2f}, {hi:.2f}]"


def _md(df: pd.DataFrame) -> str:
    return df.to_markdown(index=False, disable_numparse=True) if len(df) else "_(none)_"


def _escape(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", s).strip("-") or "suite"


# --------------------------------------------------------------------------- tables


def final_success_table(results: pd.DataFrame, *, frame: int | None = None, n_boot: int = 2000, ci: float = 0.95,
                        seed: int = 0) -> pd.DataFrame:  # fmt: skip
    """Per (suite, task, variant): the mean over seeds of each run's final success, with a
    bootstrap CI over seeds. Columns: suite, task, variant, n_seeds, frame_min, frame_max, mean,
    ci_low, ci_high (frame_min/max: the final eval frames of its runs)."""
    fin = final_scores(results, frame=frame)
    rows = []
    for key, g in fin.groupby(CURVE_KEY, sort=False):
        m, lo, hi = bootstrap_mean_ci(g["success_rate"].to_numpy(), n_boot=n_boot, ci=ci, rng=_rng(seed, "final", *key))
        rows.append((*key, len(g), int(g["frame"].min()), int(g["frame"].max()), float(m), float(lo), float(hi)))
    return pd.DataFrame(rows, columns=CURVE_KEY + ["n_seeds", "frame_min", "frame_max", "mean", "ci_low", "ci_high"])


def _by_suite(df: pd.DataFrame, suites: list[str], render) -> str:
    """One Markdown section per suite when there are several."""
    if len(suites) == 1:
        return render(df[df["suite"] == suites[0]])
    return "\n\n".join(f"### {_escape(s)}\n\n{render(df[df['suite'] == s])}" for s in suites)


def _pivot(df: pd.DataFrame, variants: list[str], fmt) -> pd.DataFrame:
    """Rows: tasks; columns: variants; cells: fmt(row as a dict)."""
    tasks = _order(df["task"])
    cols = [v for v in variants if v in set(df["variant"])]
    out = pd.DataFrame({"task": tasks})
    for v in cols:
        cell = {r["task"]: fmt(r) for r in df[df["variant"] == v].to_dict("records")}
        out[_escape(v)] = [cell.get(t, "-") for t in tasks]
    return out


def _threshold_md(ft: pd.DataFrame, variants: list[str], thresholds: Sequence[float]) -> str:
    parts = []
    for t in thresholds:
        col = threshold_column(t)
        tab = _pivot(ft, variants, lambda r, col=col: frames_label(r[col]))
        parts.append(f"**Frames to {t:.0%} success** (seed-mean curve)\n\n{_md(tab)}")
    tab = _pivot(ft, variants, lambda r: frames_label(r["solved_at"]))
    parts.append(f"**Frames to solved** (seed-mean curve: {SOLVED_RULE})\n\n{_md(tab)}")
    last = ft.groupby("task", sort=False)["last_frame"].max()
    # "; " between entries: a frame count that is not round (100,100) has commas of its own
    parts.append("Evaluated up to: " + "; ".join(f"{_escape(k)} {frames_label(v)}" for k, v in last.items()) + ".")
    return "\n\n".join(parts)


def _aggregates_md(ag: pd.DataFrame) -> str:
    tab = pd.DataFrame({
        "variant": ag["variant"].map(_escape), "tasks": ag["n_tasks"], "runs": ag["n_runs"],
        "IQM [95% CI]": [_ci(*r) for r in ag[["iqm", "iqm_low", "iqm_high"]].itertuples(index=False)],
        "mean [95% CI]": [_ci(*r) for r in ag[["mean", "mean_low", "mean_high"]].itertuples(index=False)],
    })  # fmt: skip
    return _md(tab)


def _improvement_md(imp: pd.DataFrame) -> str:
    tab = pd.DataFrame({
        "X": imp["x"].map(_escape), "Y": imp["y"].map(_escape), "tasks": imp["n_tasks"],
        "P(X > Y) [95% CI]": [_ci(*r) for r in imp[["p", "ci_low", "ci_high"]].itertuples(index=False)],
    })  # fmt: skip
    return _md(tab)


def _final_md(fs: pd.DataFrame, variants: list[str]) -> str:
    def cell(r: dict) -> str:
        s = _ci(r["mean"], r["ci_low"], r["ci_high"])
        return s + (f" (n={r['n_seeds']})" if fs["n_seeds"].nunique() > 1 else "")

    return _md(_pivot(fs, variants, cell))


def _variants_md(df: pd.DataFrame, variants: list[str]) -> str:
    cols = [c for c in ("method", "obs", "policy", "value", "success") if c in df.columns]
    runs = df.groupby(["suite", "variant"], sort=False).apply(
        lambda g: len(g[["task", "seed"]].drop_duplicates()), include_groups=False)
    rows = []
    for v in [v for v in variants if v in set(df["variant"])]:
        g = df[df["variant"] == v]
        row = {"variant": _escape(v)}
        for c in cols:
            vals = _order(g[c].astype(str))
            row[c] = _escape(", ".join(vals))
        row["runs"] = int(runs.xs(v, level="variant").sum())
        rows.append(row)
    text = _md(pd.DataFrame(rows))
    if "sources" in df.columns:
        src = []
        for v in [v for v in variants if v in set(df["variant"])]:
            for s in _order(df.loc[df["variant"] == v, "sources"].dropna().astype(str)):
                try:
                    parsed = json.loads(s)
                except json.JSONDecodeError:
                    parsed = s
                if parsed in ({}, [], "", None):
                    continue
                shown = json.dumps(parsed, sort_keys=True) if not isinstance(parsed, str) else parsed
                src.append(f"- {_escape(v)}: `{shown}`")
        if src:
            text += "\n\nPrior sources:\n\n" + "\n".join(src)
    return text


def _videos_md(filmed: pd.DataFrame | None, out_dir: Path, suites: list[str], variants: list[str],
               html: bool = False) -> str | None:  # fmt: skip
    """A table per suite: task, variant, and the first and last evaluation videos of the run in
    `filmed` (suite, task, variant, seed, directory), linked relative to the report (so the links
    work where the bench directory is): as stills linking to each MP4, or with `html` as the
    videos themselves, playing inline. Stills an earlier render left in stills/ that this one
    does not link (e.g. of runs now left out by --finished) are deleted."""
    stills, shown = out_dir / "stills", set()

    def cell(r: dict, frame: int, video: Path) -> str:
        link = posixpath.join(*Path(os.path.relpath(video, out_dir)).parts)
        label = frames_label(frame)
        if html:  # muted: browsers autoplay only muted videos
            return f'<video src="{link}" autoplay muted loop playsinline controls></video><br>frame {label}'
        name = f"{_slug(r['suite'])}-{_slug(r['task'])}-{_slug(r['variant'])}-seed{r['seed']}-frame{frame}.png"
        shown.add(name)
        png = still(video, stills / name).relative_to(out_dir).as_posix()
        return f"[![{_escape(r['variant'])} at {label}]({png})]({link})<br>frame {label}"

    parts = []
    for suite in suites if filmed is not None else ():
        sub = filmed[filmed["suite"] == suite]
        rows = []
        for task in _order(sub["task"]):
            for v in [v for v in variants if v in set(sub.loc[sub["task"] == task, "variant"])]:
                r = sub[(sub["task"] == task) & (sub["variant"] == v)].iloc[0].to_dict()
                videos = run_videos(r["directory"])
                if videos:  # none: filmed nothing (--video-every 0), or a run from before videos
                    rows.append({"task": _escape(task), "variant": f"{_escape(v)} (seed {r['seed']})",
                                 "first evaluation": cell(r, *videos[0]),
                                 "last evaluation": cell(r, *videos[-1])})  # fmt: skip
        if rows:
            table = _md(pd.DataFrame(rows))
            parts.append(table if len(suites) == 1 else f"### {_escape(suite)}\n\n{table}")
    if not html:
        for stale in (p for p in stills.glob("*.png") if p.name not in shown):
            stale.unlink()
    return "\n\n".join(parts) or None


def _warnings(df: pd.DataFrame) -> list[str]:
    """Uneven data that changes how the curves and tables read."""
    out = []
    last = df.groupby(CURVE_KEY + ["seed"], sort=False)["frame"].max().reset_index()
    for key, g in last.groupby(CURVE_KEY, sort=False):
        if g["frame"].nunique() > 1:
            ends = "; ".join(f"seed {s}: {frames_label(f)}" for s, f in zip(g["seed"], g["frame"]))
            out.append(f"{' / '.join(map(_escape, key))}: seeds end at different frames ({ends}); the curve stops "
                       f"at the last frame all seeds reached; final success uses each run's last evaluation")  # fmt: skip
    seeds = df.groupby(CURVE_KEY, sort=False)["seed"].nunique()
    for suite in _order(df["suite"]):
        s = seeds.xs(suite, level="suite")
        if s.nunique() > 1:
            out.append(f"{_escape(suite)}: unequal seed counts ({s.min()}-{s.max()} per task and variant)")
        tv = df[df["suite"] == suite].groupby("variant", sort=False)["task"].nunique()
        if tv.nunique() > 1:
            out.append(f"{_escape(suite)}: variants ran on different task sets ({', '.join(f'{_escape(k)}: {v}' for k, v in tv.items())}"
                       f" tasks); aggregates use each variant's own tasks, P(X > Y) the tasks both ran")  # fmt: skip
    return out


# --------------------------------------------------------------------------- the report


def write_report(results: pd.DataFrame, out_dir: Path, prior_lines: pd.DataFrame | None = None,
                 meta: dict | None = None, *, variant_order: Sequence[str] | None = None,
                 frame: int | None = None, n_boot: int = 10_000, seed: int = 0,
                 title: str | None = None, filmed: pd.DataFrame | None = None,
                 sweep: tuple[str, dict[str, float]] | None = None,
                 figures: dict[str, Sequence[str]] | None = None) -> Path:  # fmt: skip
    """Write the figures, tables and README.md into `out_dir`; returns the README's path.
    `meta`: provenance shown at the top (command, commit, hardware, date, scale, and any other
    key; see `collect_meta`). `frame`: compare final success at this budget instead of each run's
    last evaluation. `variant_order`: legend and table order (default: first appearance).
    `filmed`: one run directory per suite, task and variant (columns suite, task, variant, seed,
    directory) whose evaluation videos the report shows as stills. `sweep` (label, {variant:
    value}): also draw those variants against their value (priorzoo.report.sweep). `figures`
    ({name: variants}): also draw those variants in a curves figure of their own (a suite's
    [[figures]]; one without runs yet is left out)."""
    df = validate_results(results)
    pl = validate_prior_lines(prior_lines)
    out_dir = writable_dir(Path(out_dir), "report directory")
    suites = _order(df["suite"])
    present = _order(df["variant"])
    variants = [v for v in variant_order or [] if v in present] + [v for v in present if v not in (variant_order or [])]

    curves = curve_summary(df, n_boot=max(1000, n_boot // 5), seed=seed)
    colors = variant_colors(variants)  # the same colour for a variant in every figure
    figs = {"curves": (df, title)}
    if len(suites) > 1:
        figs.update({f"curves-{_slug(s)}": (df[df["suite"] == s], s) for s in suites})
    drawn = {name: names for name, names in (figures or {}).items() if df["variant"].isin(names).any()}
    figs.update({f"curves-{_slug(name)}": (df[df["variant"].isin(names)], f"{title or ', '.join(suites)}: {name}")
                 for name, names in drawn.items()})  # fmt: skip
    curve_index = curves.set_index(["suite", "variant"]).index
    trained_with = set(prior_line_owners(df, variants))  # the prior lines some variant trains with
    for stem, (sub, fig_title) in figs.items():
        keys = curve_index.isin(list(zip(sub["suite"], sub["variant"])))
        # a figure of some variants draws their priors' lines, and those of priors no variant trains with
        own = set(prior_line_owners(sub, list(sub["variant"].unique())))  # a set: the variants' order is moot
        lines = None if pl is None else pl[~pl["name"].isin(trained_with - own)]
        fig = plot_curves(sub, lines, curves=curves[keys], variant_order=variants, colors=colors, seed=seed,
                          title=fig_title)  # fmt: skip
        save_figure(fig, out_dir / stem)

    ft = frames_to_threshold(df, THRESHOLDS)
    ft_csv = ft.copy()
    for col in [threshold_column(t) for t in THRESHOLDS] + ["solved_at"]:
        ft_csv[col] = ft_csv[col].astype(object).where(ft_csv[col].notna(), NOT_REACHED)
    ft_csv.to_csv(out_dir / "frames_to_threshold.csv", index=False, float_format="%.6g")
    ft_md = _by_suite(ft, suites, lambda d: _threshold_md(d, variants, THRESHOLDS))
    (out_dir / "frames_to_threshold.md").write_text(f"# Frames to threshold\n\n{ft_md}\n")

    fs = final_success_table(df, frame=frame, n_boot=max(1000, n_boot // 5), seed=seed)
    fs.to_csv(out_dir / "final_success.csv", index=False, float_format="%.6g")
    fs_md = _by_suite(fs, suites, lambda d: _final_md(d, variants))
    (out_dir / "final_success.md").write_text(f"# Final success per task\n\n{fs_md}\n")

    ag = aggregate_metrics(df, frame=frame, n_boot=n_boot, seed=seed)
    ag.to_csv(out_dir / "aggregates.csv", index=False, float_format="%.6g")
    ag_md = _by_suite(ag, suites, _aggregates_md)
    (out_dir / "aggregates.md").write_text(f"# Aggregates across tasks (final success)\n\n{ag_md}\n")

    imp = improvement_table(df, frame=frame, n_boot=n_boot, seed=seed)
    imp.to_csv(out_dir / "improvement.csv", index=False, float_format="%.6g")
    imp_md = _by_suite(imp, suites, _improvement_md) if len(imp) else "_(needs two variants on a common task)_"
    (out_dir / "improvement.md").write_text(f"# Probability of improvement\n\n{imp_md}\n")

    videos_md = _videos_md(filmed, out_dir, suites, variants)
    sweep_md = _sweep_md(df, pl, out_dir, sweep, n_boot, seed) if sweep is not None else None
    readme = out_dir / "README.md"
    sections = (df, pl, meta or {}, suites, variants, ft_md, fs_md, ag_md, imp_md, frame, title, list(drawn))
    readme.write_text(_readme(*sections, videos_md, sweep_md))
    page = _readme(*sections, _videos_md(filmed, out_dir, suites, variants, html=True), sweep_md, html=True)
    (out_dir / "index.html").write_text(_html(page, title or f"Benchmark report: {', '.join(suites)}"))
    return readme


STYLE = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
         "table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #ccc;padding:3px 8px;text-align:left}"
         "img{max-width:100%}video{width:168px;image-rendering:pixelated}")  # fmt: skip


def _html(markdown_text: str, title: str) -> str:
    """The report's Markdown as a standalone web page (its tables, figures and raw <video> tags)."""
    import html

    import markdown

    body = markdown.markdown(markdown_text, extensions=["tables"])
    return (f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{html.escape(title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n")


def _sweep_md(df: pd.DataFrame, pl: pd.DataFrame | None, out_dir: Path, sweep: tuple[str, dict[str, float]],
              n_boot: int, seed: int) -> str | None:  # fmt: skip
    """sweep.png/.pdf and sweep.csv; the README's section (None: no swept variant has runs)."""
    label, values = sweep
    if not df.variant.isin(list(values)).any():
        return None
    tasks = shared_tasks(df, values)
    if not tasks:
        for stale in ("sweep.png", "sweep.pdf", "sweep.csv"):  # from an earlier render of this report
            (out_dir / stale).unlink(missing_ok=True)
        return "No task has runs of every swept variant yet: nothing to draw."
    table = sweep_table(df, pl, values, n_boot=n_boot, seed=seed)
    save_figure(plot_sweep(table, label), out_dir / "sweep")
    table.to_csv(out_dir / "sweep.csv", index=False, float_format="%.6g")
    shown = pd.DataFrame({
        label: table["value"].map(lambda v: f"{v:g}"), "variant": table["variant"].map(_escape),
        "final success": [_ci(p, lo, hi) for p, lo, hi in zip(table.final, table.final_low, table.final_high)],
        "frames to 90% (mean over tasks)": table["frames_to_90"].map(frames_label),
        "tasks at 90%": [f"{r} of {n}" for r, n in zip(table.reached_90, table.n_tasks)],
        "prior alone": table["prior_alone"].map(lambda x: "-" if pd.isna(x) else f"{x:.2f}"),
    })  # fmt: skip
    return (f"![Sweep](sweep.png)\n\nFinal success: mean over every run with a 95% stratified-bootstrap interval; "
            "frames to 90%: the seed-mean curve's first evaluation at 90%, averaged over tasks, a task that never "
            "gets there counting as its budget; prior alone: the variant's policy prior executed on its own, mean "
            f"over the same tasks. Every point covers the {len(tasks)} task(s) all swept variants have runs on: "
            f"{', '.join(tasks)}. [PDF](sweep.pdf), [CSV](sweep.csv)\n\n{_md(shown)}")


def _readme(df, pl, meta, suites, variants, ft_md, fs_md, ag_md, imp_md, frame, title, figures, videos_md=None,
            sweep_md=None, html: bool = False) -> str:  # fmt: skip
    """The report in Markdown; `html`: the text of index.html instead (videos inline, not stills)."""
    n_runs = len(df[["suite", "task", "variant", "seed"]].drop_duplicates())
    seeds = df.groupby(CURVE_KEY)["seed"].nunique()
    seeds_txt = str(seeds.min()) if seeds.min() == seeds.max() else f"{seeds.min()}-{seeds.max()}"
    head = title or f"Benchmark report: {', '.join(suites)}"
    L = [f"# {_escape(head)}", ""]
    keys = [k for k in META_ORDER if k in meta] + [k for k in meta if k not in META_ORDER]
    if keys:
        L += ["| | |", "|---|---|"]
        for k in keys:
            v = meta[k]
            v = json.dumps(v, sort_keys=True) if isinstance(v, dict | list) else str(v)
            L.append(f"| {k} | `{_escape(v)}` |" if k in ("command", "commit") else f"| {k} | {_escape(v)} |")
        L.append("")
    L += [f"{n_runs} runs: {df['task'].nunique()} task(s) x {df['variant'].nunique()} variant(s) x {seeds_txt} seed(s), "
          f"{len(df)} evaluations, frames {frames_label(df['frame'].min())} to {frames_label(df['frame'].max())}.", ""]  # fmt: skip
    warn = _warnings(df)
    if warn:
        L += ["**Note:**", ""] + [f"- {w}" for w in warn] + [""]

    L += ["## Success-rate curves", ""]
    band = ("Lines: eval success rate (fraction of eval episodes that succeed), mean over seeds; shaded: 95% "
            "percentile-bootstrap interval over seeds.")  # fmt: skip
    if pl is not None and len(pl):
        band += " Dashed horizontal lines: priors evaluated on their own (no learning)."
    if len(suites) == 1:
        L += ["![Success-rate curves](curves.png)", "", f"{band} [PDF](curves.pdf)", ""]
    else:
        L += [f"{band} All suites in one figure: [curves.png](curves.png), [PDF](curves.pdf).", ""]
        for s in suites:
            L += [f"### {_escape(s)}", "", f"![Success-rate curves, {_escape(s)}](curves-{_slug(s)}.png)",
                  "", f"[PDF](curves-{_slug(s)}.pdf)", ""]  # fmt: skip
    for name in figures:
        L += [f"### {_escape(name)}", "", f"![Success-rate curves, {_escape(name)}](curves-{_slug(name)}.png)",
              "", f"[PDF](curves-{_slug(name)}.pdf)", ""]  # fmt: skip

    if videos_md:
        L += ["## Evaluation videos", "", "The filmed episode (the first of each evaluation) of one seed per task and "
              "variant, at its first and its last evaluation" + (": " if html else ": four frames from reset to "
              "the horizon; ") + "the bar turns green at the steps where the task is solved." +
              ("" if html else " Click a still for its MP4 (all play inline in [index.html](index.html))."), "",
              videos_md, ""]  # fmt: skip
    if sweep_md:
        L += ["## Sweep", "", sweep_md, ""]
    L += ["## Variants", "", _by_suite(df, suites, lambda d: _variants_md(d, variants)), ""]
    if pl is not None and len(pl):
        tab = pl.copy()
        tab["success_rate"] = tab["success_rate"].map(lambda x: f"{x:.2f}")
        cols = [c for c in ("suite", "task", "name", "success_rate") if c in tab.columns]
        L += ["## Priors evaluated alone", "", _md(tab[cols].map(_escape)), ""]
    when = f"at the last evaluation at or before {frames_label(frame)}" if frame is not None else "at each run's last evaluation"
    L += ["## Frames to threshold", "", ft_md, "", "([CSV](frames_to_threshold.csv))", "",
          "## Final success per task", "", f"Mean over seeds of the success rate {when}, with a 95% bootstrap "
          "interval over seeds.", "", fs_md, "", "([CSV](final_success.csv))", "",
          "## Aggregates across tasks", "", f"Final success ({when}) of every run, pooled over tasks: interquartile "
          "mean (IQM) and mean, with 95% stratified-bootstrap intervals (runs resampled within each task).", "",
          ag_md, "", "([CSV](aggregates.csv))", "",
          "## Probability of improvement", "", "P(X > Y): the probability that a run of X has a higher final "
          "success than a run of Y on the same task (ties count half), averaged over the tasks both ran; 95% "
          "stratified-bootstrap interval.", "", imp_md, "", "([CSV](improvement.csv))", "",
          "## Method", "",
          "- Curves use the eval frames every seed of a task and variant has; the band and all intervals are "
          "percentile bootstraps (seeded, so reruns give the same numbers).",
          "- Frames to threshold: the first eval frame at which the mean over seeds is at least the threshold; "
          f"solved: {SOLVED_RULE}.",
          "- IQM, mean, P(X > Y) and their stratified bootstrap follow rliable (Agarwal et al., 2021), "
          "implemented in `priorzoo.report.stats` with numpy/scipy.",
          "- With few seeds (the paper uses 3) the intervals are coarse: a bootstrap over 3 values has at most "
          "10 distinct resamples.", ""]  # fmt: skip
    return "\n".join(L)
