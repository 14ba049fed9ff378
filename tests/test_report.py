"""The report library on synthetic results with known structure: exact frames-to-threshold, IQM
and probability of improvement against hand computations, deterministic bootstrap CIs, and a
report directory with every file (fast: no training, no environments)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import LineCollection
from matplotlib.colors import to_hex

from priorzoo.errors import UsageError
from priorzoo.report import (
    aggregate_metrics,
    bootstrap_mean_ci,
    collect_meta,
    curve_summary,
    final_scores,
    frames_to_threshold,
    improvement_table,
    iqm,
    load_results,
    probability_of_improvement,
    probability_of_improvement_ci,
    stratified_bootstrap_ci,
    write_report,
)
from priorzoo.report.figures import alone_name, plot_curves, prior_line_styles
from priorzoo.report.sweep import plot_sweep, sweep_table

FRAMES = [0, 10_000, 20_000, 30_000, 40_000, 50_000]
# A: 1.0 from 20k on every seed; B: never above 0.5; C: 0.9 on every seed from 30k, never 1.0
CURVES = {
    "A": {s: [0.0, 0.5, 1.0, 1.0, 1.0, 1.0] for s in (1, 2, 3)},
    "B": {1: [0.0, 0.1, 0.3, 0.5, 0.4, 0.5], 2: [0.0, 0.0, 0.2, 0.2, 0.3, 0.4], 3: [0.0, 0.1, 0.1, 0.5, 0.5, 0.3]},
    "C": {s: [0.0, 0.3, 0.6, 0.9, 0.9, 0.9] for s in (1, 2, 3)},
}
B_FINAL_T2 = {1: 0.2, 2: 0.5, 3: 0.1}  # on task t2, B's last point differs from t1


def known_results(variants=("A", "B", "C"), tasks=("t1", "t2"), suite="s") -> pd.DataFrame:
    rows = []
    for task in tasks:
        for v in variants:
            for seed, curve in CURVES[v].items():
                curve = list(curve)
                if v == "B" and task == "t2":
                    curve[-1] = B_FINAL_T2[seed]
                for f, sr in zip(FRAMES, curve):
                    rows.append(dict(suite=suite, task=task, variant=v, seed=seed, frame=f, success_rate=sr,
                                     **{"return": sr * 10}, wall_time=f / 100, obs="state", method="fac",
                                     policy="discretized", value="goal-distance", success="env",
                                     run_id=f"{task}-{v}-{seed}", sources='{"policy": "scripted"}'))  # fmt: skip
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def results() -> pd.DataFrame:
    return known_results()


def test_frames_to_threshold_exact(results):
    ft = frames_to_threshold(results).set_index(["task", "variant"])
    for task in ("t1", "t2"):
        assert ft.loc[(task, "A"), "frames_to_1.0"] == 20_000
        assert ft.loc[(task, "A"), "frames_to_0.9"] == 20_000
        assert pd.isna(ft.loc[(task, "B"), "frames_to_1.0"]) and pd.isna(ft.loc[(task, "B"), "frames_to_0.9"])
        # the mean of three 0.9s is 0.9000000000000001 or 0.8999999999999999 in floats: still "reached"
        assert ft.loc[(task, "C"), "frames_to_0.9"] == 30_000
        assert pd.isna(ft.loc[(task, "C"), "frames_to_1.0"])
        assert ft.loc[(task, "A"), "n_seeds"] == 3 and ft.loc[(task, "A"), "last_frame"] == 50_000
        assert ft.loc[(task, "A"), "solved_at"] == 20_000  # 100% at 20k and never below 90% after
        assert pd.isna(ft.loc[(task, "C"), "solved_at"])  # 90% holds, 100% never reached


@pytest.mark.parametrize("curve, solved", [
    ([0.0, 1.0, 1.0, 0.85, 1.0, 1.0], 40_000),  # 100% held at 10k-20k falls to 0.85; 40k-50k holds
    ([0.0, 1.0, 0.95, 1.0, 1.0, 0.9], 30_000),  # 10k: the next eval is not at 100%; 30k: it is, then 0.9
    ([0.0, 0.0, 0.5, 0.5, 0.9, 1.0], None),  # 100% at the last eval only: nothing after it holds it
    ([0.0, 1.0, 1.0, 1.0, 1.0, 0.85], None),  # held at 10k-40k, but below 90% at the end
    ([1.0, 1.0, 1.0, 1.0, 1.0, 1.0], 0),
])  # fmt: skip
def test_solved_needs_the_success_to_hold(curve, solved):
    """Solved = the first eval at 100% seed-mean that is at 100% again at the next eval and never
    below 90% later: 100% only at the last eval is not solved, nor a 100% that drops to 0.85."""
    rows = [dict(suite="s", task="t", variant="V", seed=1, frame=f, success_rate=sr) for f, sr in zip(FRAMES, curve)]
    ft = frames_to_threshold(pd.DataFrame(rows))
    assert (pd.isna(ft["solved_at"].iloc[0]) if solved is None else ft["solved_at"].iloc[0] == solved), ft


def test_iqm_hand_computed():
    assert iqm(np.arange(1, 9)) == pytest.approx(4.5)  # drop 1, 2 and 7, 8: mean(3, 4, 5, 6)
    assert iqm([0, 0, 0, 1, 1, 1, 1, 10]) == pytest.approx(0.75)  # mean(0, 1, 1, 1)
    assert iqm([3.0, 1.0, 2.0]) == pytest.approx(2.0)  # int(0.75) = 0 dropped: the mean
    # stratified bootstrap: the point estimate is the IQM of all runs pooled
    p, lo, hi = stratified_bootstrap_ci([np.arange(1, 5), np.arange(5, 9)], iqm, n_boot=500, rng=0)
    assert p == pytest.approx(4.5) and lo <= p <= hi


def test_aggregates_known(results):
    ag = aggregate_metrics(results, n_boot=1000, seed=0).set_index("variant")
    a = ag.loc["A"]
    assert (a.iqm, a.iqm_low, a.iqm_high, a["mean"]) == (1.0, 1.0, 1.0, 1.0)
    assert (a.n_tasks, a.n_runs) == (2, 6)
    # B's final success: t1 [0.5, 0.4, 0.3], t2 [0.2, 0.5, 0.1] -> sorted 0.1 0.2 0.3 0.4 0.5 0.5,
    # int(0.25 * 6) = 1 dropped at each end -> mean(0.2, 0.3, 0.4, 0.5) = 0.35; mean = 2.0 / 6
    b = ag.loc["B"]
    assert b.iqm == pytest.approx(0.35) and b["mean"] == pytest.approx(2.0 / 6)
    assert b.iqm_low <= b.iqm <= b.iqm_high and b.mean_low <= b["mean"] <= b.mean_high
    assert 0 <= b.iqm_low < b.iqm_high <= 1
    again = aggregate_metrics(results, n_boot=1000, seed=0).set_index("variant")
    pd.testing.assert_frame_equal(ag, again)


def test_probability_of_improvement(results):
    imp = improvement_table(results, n_boot=500, seed=0).set_index(["x", "y"])
    assert len(imp) == 6  # every ordered pair of 3 variants
    ab, ba = imp.loc[("A", "B")], imp.loc[("B", "A")]
    assert (ab.p, ab.ci_low, ab.ci_high) == (1.0, 1.0, 1.0)
    assert (ba.p, ba.ci_low, ba.ci_high) == (0.0, 0.0, 0.0)
    assert imp.loc[("A", "C"), "p"] == 1.0 and imp.loc[("C", "B"), "p"] == 1.0
    # ties count half: x = [1, 0] vs y = [0] -> (1 + 0.5) / 2; averaged over tasks
    assert probability_of_improvement({"t": np.array([1.0, 0.0])}, {"t": np.array([0.0])}) == pytest.approx(0.75)
    assert probability_of_improvement({"t": [1.0], "u": [0.0]}, {"t": [0.0], "u": [1.0]}) == pytest.approx(0.5)
    p, lo, hi = probability_of_improvement_ci({"t": [0.2, 0.6, 0.9]}, {"t": [0.1, 0.5, 0.7]}, n_boot=500, rng=1)
    assert p == pytest.approx(6 / 9) and lo <= p <= hi and lo < hi


def test_bootstrap_ci_contains_mean_and_is_seeded():
    x = np.random.default_rng(3).uniform(size=(5, 7))
    m, lo, hi = bootstrap_mean_ci(x, n_boot=500, rng=7)
    assert np.allclose(m, x.mean(0)) and np.all(lo <= m) and np.all(m <= hi) and np.all(lo < hi)
    m2, lo2, hi2 = bootstrap_mean_ci(x, n_boot=500, rng=7)
    assert np.array_equal(lo, lo2) and np.array_equal(hi, hi2)
    _, lo3, _ = bootstrap_mean_ci(x, n_boot=500, rng=8)
    assert not np.array_equal(lo, lo3)
    m1, lo1, hi1 = bootstrap_mean_ci(x[:1], n_boot=500, rng=7)  # one seed: a zero-width band
    assert np.array_equal(m1, lo1) and np.array_equal(m1, hi1)


def test_curve_summary(results):
    cs = curve_summary(results, n_boot=500, seed=0)
    assert len(cs) == 2 * 3 * len(FRAMES)
    assert (cs.ci_low <= cs["mean"] + 1e-12).all() and (cs["mean"] <= cs.ci_high + 1e-12).all()
    b1 = cs[(cs.task == "t1") & (cs.variant == "B")]
    assert np.allclose(b1["mean"], np.mean([CURVES["B"][s] for s in (1, 2, 3)], axis=0))
    pd.testing.assert_frame_equal(cs, curve_summary(results, n_boot=500, seed=0))
    # a group's band depends only on its own data and the seed
    alone = curve_summary(results[results.variant == "B"], n_boot=500, seed=0)
    pd.testing.assert_frame_equal(alone.reset_index(drop=True), cs[cs.variant == "B"].reset_index(drop=True))


def test_unfinished_seed_alignment_and_duplicates():
    df = known_results(variants=("A",), tasks=("t1",))
    df = df[~((df.seed == 3) & (df.frame > 30_000))]  # seed 3 still running
    cs = curve_summary(df, n_boot=200)
    assert cs.frame.max() == 30_000 and (cs.n_seeds == 3).all()
    interp = curve_summary(df, n_boot=200, align="interpolate")
    assert interp.frame.max() == 30_000
    fin = final_scores(df).set_index("seed")
    assert fin.loc[3, "frame"] == 30_000 and fin.loc[1, "frame"] == 50_000
    assert final_scores(df, frame=25_000).frame.max() == 20_000
    # a table built by concatenation (repeated index labels) and a re-evaluated frame: no double counting
    dup = pd.concat([df, df.iloc[[0]].assign(success_rate=1.0)])
    cs2 = curve_summary(dup, n_boot=200)
    assert len(cs2) == len(cs)
    first = cs2[(cs2.frame == 0)]["mean"].iloc[0]
    assert first == pytest.approx(1 / 3)  # the last duplicate wins: seed 1 at frame 0 is now 1.0
    with pytest.raises(UsageError):
        curve_summary(df.assign(success_rate=2.0))


def test_write_report_files(tmp_path, results):
    from PIL import Image

    lines = pd.DataFrame({"task": ["t1", "t2"], "name": ["policy prior alone: discretized"] * 2,
                          "success_rate": [0.45, 0.95]})  # fmt: skip
    meta = {"command": "priorzoo bench fig3 --scale cpu", "commit": "abc123-dirty", "hardware": "2 CPU cores",
            "scale": "cpu"}  # fmt: skip
    readme = write_report(results, tmp_path / "rep", lines, meta, n_boot=300)
    out = tmp_path / "rep"
    assert readme == out / "README.md"
    for name in ("curves.png", "curves.pdf", "frames_to_threshold.md", "frames_to_threshold.csv",
                 "aggregates.md", "aggregates.csv", "improvement.md", "improvement.csv", "README.md"):  # fmt: skip
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    text = readme.read_text()
    assert "](curves.png)" in text and "curves.pdf" in text
    for s in ("priorzoo bench fig3 --scale cpu", "abc123-dirty", "2 CPU cores", "not reached", "20k",
              "policy prior alone: discretized", "IQM", "P(X > Y)"):  # fmt: skip
        assert s in text, s
    ft = pd.read_csv(out / "frames_to_threshold.csv")
    assert set(ft.loc[ft.variant == "B", "frames_to_1.0"]) == {"not reached"}
    assert set(ft.loc[ft.variant == "A", "frames_to_1.0"]) == {"20000"}
    with Image.open(out / "curves.png") as im:
        w, h = im.size
    assert 700 <= w <= 4000 and 400 <= h <= 3000 and 1.2 < w / h < 4
    assert (out / "curves.pdf").read_bytes()[:4] == b"%PDF"
    # the same inputs give the same tables
    write_report(results, tmp_path / "rep2", lines, meta, n_boot=300)
    for name in ("aggregates.csv", "improvement.csv", "frames_to_threshold.csv", "README.md"):
        assert (out / name).read_text() == (tmp_path / "rep2" / name).read_text(), name


def test_frame_lists_stay_readable_when_a_count_is_not_round(tmp_path):
    # some runs evaluate last just past a round frame count (bin-picking: 100,100 frames)
    df = known_results(variants=("A",))
    df.loc[(df.task == "t1") & (df.frame == 50_000), "frame"] = 50_100
    df.loc[(df.task == "t2") & (df.frame == 50_000) & (df.seed == 1), "frame"] = 50_100
    text = write_report(df, tmp_path, n_boot=200).read_text()
    assert "Evaluated up to: t1 50,100; t2 40k." in text
    assert "t2 / A: seeds end at different frames (seed 1: 50,100; seed 2: 50k; seed 3: 50k)" in text


def test_write_report_several_suites(tmp_path):
    df = pd.concat([known_results(("A", "B"), suite="fig2"), known_results(("A", "C"), tasks=("t1",), suite="fig3")])
    readme = write_report(df, tmp_path, n_boot=200)
    text = readme.read_text()
    for s in ("fig2", "fig3"):
        assert (tmp_path / f"curves-{s}.png").is_file() and f"](curves-{s}.png)" in text
    assert (tmp_path / "curves.png").is_file()
    imp = pd.read_csv(tmp_path / "improvement.csv")
    assert set(zip(imp.suite, imp.x, imp.y)) == {("fig2", "A", "B"), ("fig2", "B", "A"), ("fig3", "A", "C"), ("fig3", "C", "A")}


def test_a_suites_figures_draw_their_variants_apart(tmp_path, results, monkeypatch):
    """A suite's [[figures]]: curves-<name> holds only its variants (and its suite's title), beside
    the figure of all; a figure none of whose variants has runs yet is left out."""
    import priorzoo.report.report as report

    legends = {}
    save = report.save_figure

    def recording_save(fig, path):
        legends[path.name] = ([t.get_text() for t in fig.legends[0].get_texts()], fig.get_suptitle())
        save(fig, path)

    monkeypatch.setattr(report, "save_figure", recording_save)
    figures = {"first two": ["B", "A"], "not run yet": ["absent"]}
    # C's prior line is left out of a figure without C; a prior no variant trains with is drawn in each
    results = results.assign(policy=results.variant.map({"A": "expert", "B": "expert", "C": "discretized-50"}))
    lines = pd.DataFrame([dict(task=t, name=alone_name(p), success_rate=0.3)
                          for t in ("t1", "t2") for p in ("expert", "discretized-50", "distilled")])  # fmt: skip
    text = write_report(results, tmp_path, lines, n_boot=200, title="tiny", figures=figures).read_text()
    names, title = legends["curves-first-two"]
    assert [n for n in names if n in ("A", "B", "C")] == ["A", "B"] and title.startswith("tiny: first two")
    assert {n for n in names if n.startswith("alone")} == {"alone: expert", "alone: distilled"}, names
    assert {n for n in legends["curves"][0] if n.startswith("alone")} == set(lines.name)
    assert "C" in legends["curves"][0] and set(legends) == {"curves", "curves-first-two"}
    assert "### first two" in text and "](curves-first-two.png)" in text and "not run yet" not in text
    assert (tmp_path / "curves-first-two.png").is_file() and (tmp_path / "curves-first-two.pdf").is_file()


def test_every_prior_line_has_its_own_style(results):
    styles = prior_line_styles([f"p{i}" for i in range(30)])
    assert len(set(styles.values())) == 30
    # Fig. 5 draws one prior-alone line per policy prior: six here, more than either cycle's length
    names = ["alone: expert"] + [f"alone: discretized-{k}" for k in (0, 20, 50, 80, 100)]
    lines = pd.DataFrame([dict(task=t, name=n, success_rate=0.1 * i) for t in ("t1", "t2")
                          for i, n in enumerate(names)])  # fmt: skip
    fig = plot_curves(results, lines, seed=0)
    legend = {t.get_text(): h for t, h in zip(fig.legends[0].get_texts(), fig.legends[0].legend_handles)}
    drawn = [line for ax in fig.axes for line in ax.get_lines() if len(set(line.get_ydata())) == 1]
    plt.close(fig)
    assert len(drawn) == 2 * len(names)  # one horizontal line per (task, prior)
    want = prior_line_styles(names)
    assert len(set(want.values())) == len(names)
    assert [to_hex(legend[n].get_color()) for n in names] == [want[n][0] for n in names]


def test_a_prior_line_takes_the_colour_of_the_variant_it_guides(results):
    """Each prior-alone line is drawn in the colour of the first variant trained with that policy
    prior (B and C share one: B's), so the legend pairs them; a prior no variant uses keeps its
    own dark colour."""
    results = results.assign(policy=results.variant.map({"A": "expert", "B": "discretized-50", "C": "discretized-50"}))
    names = [alone_name(p) for p in ("discretized-50", "expert", "distilled")]
    lines = pd.DataFrame([dict(task=t, name=n, success_rate=0.3) for t in ("t1", "t2") for n in names])
    colors = {"A": "#123456", "B": "#654321", "C": "#abcdef"}
    fig = plot_curves(results, lines, colors=colors, seed=0)
    legend = {t.get_text(): h for t, h in zip(fig.legends[0].get_texts(), fig.legends[0].legend_handles)}
    legend = {n: to_hex(legend[n].get_color()) for n in names}
    drawn = {to_hex(line.get_color()) for ax in fig.axes for line in ax.get_lines() if len(set(line.get_ydata())) == 1}
    plt.close(fig)
    assert [legend[n] for n in names] == ["#654321", "#123456", prior_line_styles(names)[names[2]][0]]
    assert drawn == {legend[n] for n in names}


def test_load_results(tmp_path, results):
    with pytest.raises(UsageError, match="no results file") as e:
        load_results(tmp_path / "missing.csv")
    assert "\n" not in str(e.value)
    with pytest.raises(UsageError, match="no results.csv in directory"):
        load_results(tmp_path)
    results.to_csv(tmp_path / "results.csv", index=False)
    back = load_results(tmp_path)
    assert len(back) == len(results) and back.frame.dtype == np.int64
    results.drop(columns=["success_rate", "frame"]).to_csv(tmp_path / "bad.csv", index=False)
    with pytest.raises(UsageError, match="success_rate") as e:
        load_results(tmp_path / "bad.csv")
    assert "frame" in str(e.value) and "\n" not in str(e.value)
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(UsageError, match="empty"):
        load_results(tmp_path / "empty.csv")


def test_collect_meta():
    meta = collect_meta("priorzoo bench fig2")
    assert meta["command"] == "priorzoo bench fig2"
    assert {"commit", "hardware", "date", "python", "torch"} <= set(meta)
    assert "CPU" in meta["hardware"] and "GPU" in meta["hardware"]
    assert meta["commit"].startswith("unknown") or len(meta["commit"].split("-")[0]) == 40


def test_commit_is_dirty_for_code_changes_not_for_rewritten_results(tmp_path, monkeypatch):
    import subprocess

    import priorzoo.report.report as report

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    (tmp_path / "priorzoo").mkdir()
    (tmp_path / "reports").mkdir()
    (tmp_path / "priorzoo" / "agent.py").write_text("a = 1\n")
    (tmp_path / "reports" / "results.csv").write_text("frame\n0\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    monkeypatch.setattr(report, "SOURCE_ROOT", tmp_path)
    head = report.code_commit()
    assert len(head) == 40 and "dirty" not in head
    (tmp_path / "reports" / "results.csv").write_text("frame\n0\n10000\n")  # a bench appended a row
    assert report.code_commit() == head
    (tmp_path / "priorzoo" / "agent.py").write_text("a = 2\n")
    assert report.code_commit() == head + "-dirty"


def test_sweep_draws_variants_against_their_value(tmp_path, results):
    """A suite's [sweep]: final success, frames to 90% (budget when never reached) and the prior
    alone per swept variant, in the order of the values; a variant without runs is left out."""
    df = results.copy()
    df["policy"] = df.variant.map({"A": "discretized", "C": "discretized-20", "B": "discretized-50"})
    lines = pd.DataFrame([dict(task=t, name=f"alone: {p}", success_rate=s)
                          for p, s in (("discretized", 0.5), ("discretized-20", 0.3), ("discretized-50", 0.1))
                          for t in ("t1", "t2")])  # fmt: skip
    sweep = ("noise (%)", {"B": 50, "A": 0, "C": 20, "absent": 80})
    readme = write_report(df, tmp_path / "rep", lines, n_boot=300, sweep=sweep)
    table = pd.read_csv(tmp_path / "rep" / "sweep.csv")
    assert list(table.variant) == ["A", "C", "B"] and list(table.value) == [0, 20, 50]
    np.testing.assert_allclose(table.final, [1.0, 0.9, (0.5 + 0.4 + 0.3 + 0.2 + 0.5 + 0.1) / 6], rtol=1e-5)  # CSV: 6 digits
    assert list(table.frames_to_90) == [20_000, 30_000, 50_000] and list(table.reached_90) == [2, 2, 0]
    np.testing.assert_allclose(table.prior_alone, [0.5, 0.3, 0.1])
    assert (table.final_low <= table.final).all() and (table.final <= table.final_high).all()
    text = readme.read_text()
    assert "## Sweep" in text and "](sweep.png)" in text and "| 0 of 2 " in text
    assert (tmp_path / "rep" / "sweep.png").is_file() and (tmp_path / "rep" / "sweep.pdf").is_file()
    assert "## Sweep" not in write_report(df, tmp_path / "plain", lines, n_boot=300).read_text()
    # the legend sits below the axes, never over the points (the high noise levels end at 0.00)
    fig = plot_sweep(table, "noise (%)")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legend_top = fig.legends[0].get_window_extent(renderer).y1
    axes_bottom = min(ax.get_window_extent(renderer).y0 for ax in fig.axes)
    plt.close(fig)
    assert legend_top <= axes_bottom


def test_sweep_of_a_partial_suite_covers_the_tasks_all_variants_share(tmp_path, results):
    """While one swept variant has runs on t1 only, every point is over t1 (not A and B over t1
    and t2 beside C over t1), and the README names the task; no shared task: nothing drawn."""
    df = results[(results.variant != "C") | (results.task == "t1")]
    sweep = ("noise (%)", {"A": 0, "C": 20, "B": 50})
    table = sweep_table(df, None, sweep[1], n_boot=200)
    assert list(table.n_tasks) == [1, 1, 1]
    b_t1 = df[(df.variant == "B") & (df.task == "t1") & (df.frame == FRAMES[-1])]
    assert table.final.iloc[-1] == pytest.approx(b_t1.success_rate.mean())  # B differs on t2: left out
    assert "covers the 1 task(s) all swept variants have runs on: t1." in (
        write_report(df, tmp_path / "rep", None, n_boot=200, sweep=sweep).read_text())
    apart = df[((df.variant == "C") & (df.task == "t1")) | ((df.variant == "A") & (df.task == "t2"))]
    text = write_report(apart, tmp_path / "rep", None, n_boot=200, sweep=sweep).read_text()
    assert "No task has runs of every swept variant yet" in text and not (tmp_path / "rep" / "sweep.png").exists()


def _widths_by_variant(fig) -> dict[str, list[float]]:
    """Colour -> the line widths drawn for its variant on the first panel (the curve's first),
    from the curve on top down."""
    ax = fig.axes[0]
    curves = sorted((line for line in ax.get_lines() if len(line.get_xdata()) > 1), key=lambda line: -line.get_zorder())
    widths = {to_hex(line.get_color()): [line.get_linewidth()] for line in curves}
    for coll in ax.collections:
        if isinstance(coll, LineCollection):
            widths[to_hex(coll.get_colors()[0])] += list(coll.get_linewidths())
    return widths


def test_curves_that_coincide_all_show(results):
    """Variants at the same success (several at 0.00 on a task no one solves) are each drawn wider
    than the curve above it where they coincide, so every colour shows at the edges of the one on
    top; where curves differ, every curve has one width."""
    flat = results.assign(success_rate=0.0)
    fig = plot_curves(flat, seed=0)
    widths = list(_widths_by_variant(fig).values())
    plt.close(fig)
    assert len(widths) == len(set(flat.variant)) > 1
    widest = [max(w) for w in widths]
    assert widest == sorted(widest) and len(set(widest)) == len(widest), widths
    fig = plot_curves(results, seed=0)  # A, B, C apart on every segment
    widths = [w for ws in _widths_by_variant(fig).values() for w in ws]
    plt.close(fig)
    assert len(widths) == 3 and len(set(widths)) == 1, widths


def test_curves_widen_only_where_they_coincide(results):
    """B drawn equal to A from 20k to 30k only: B is wider on that one segment, nowhere else."""
    a = results[(results.variant == "A") & (results.task == "t1")]
    b = a.assign(variant="B", success_rate=np.where(a.frame.isin([20_000, 30_000]), a.success_rate, 0.0))
    fig = plot_curves(pd.concat([a, b]), seed=0)
    wide = [c for c in fig.axes[0].collections if isinstance(c, LineCollection)]
    plt.close(fig)
    assert [c.get_gid() for c in wide] == ["B"]
    assert [seg[:, 0].tolist() for seg in wide[0].get_segments()] == [[20_000, 30_000]]
