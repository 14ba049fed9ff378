"""The claims table: each check's verdict from synthetic finished runs, unfinished runs left out."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from conftest import run_cli, with_state_priors

from priorzoo.bench.claims import Better, Claim, Solves, claims_table, write_claims
from priorzoo.bench.suite import expand, load_suite, run_directory
from priorzoo.config import make_config
from priorzoo.methods import get_method

FRAMES = [0, 500, 1000]


def write_figure(root: Path, runs: dict[tuple[str, str, int], list[float]], frames: int = 1000,
                 values: dict[str, str] | None = None, configs: dict[str, dict] | None = None) -> None:  # fmt: skip
    """A bench directory: results.csv and each run's config.json; runs[(task, variant, seed)] is
    its success at FRAMES (a shorter list: a run still in progress). `values`: a variant's value
    spec (`{task}` replaced); `configs`: a variant's make_config arguments (default: FAC's state
    configuration)."""
    rows = []
    for (task, variant, seed), curve in runs.items():
        run_id = f"r{seed}{abs(hash((task, variant))) % 10**6:06d}"
        d = run_directory(root, root.name, task, variant, seed, run_id)
        d.mkdir(parents=True)
        settings = (configs or {}).get(variant, {})
        cfg = make_config("drawer-close", obs="state", priors=with_state_priors((), settings.get("method", "fac")),
                          seed=seed, frames=frames, **settings)  # fmt: skip
        (d / "config.json").write_text(cfg.dumps())
        value = (values or {}).get(variant, "none").replace("{task}", task)
        rows += [dict(suite=root.name, task=task, variant=variant, seed=seed, frame=f, success_rate=s, run_id=run_id,
                      value=value) for f, s in zip(FRAMES, curve)]  # fmt: skip
    pd.DataFrame(rows).to_csv(root / "results.csv", index=False)


def verdicts(root: Path, *claims: Claim) -> list[str]:
    return list(claims_table(root, claims).verdict)


def test_better_is_judged_by_its_probability_of_improvement_ci(tmp_path):
    runs = {}
    for task in ("a", "b"):
        for seed in (1, 2, 3):
            runs[(task, "strong", seed)] = [0.0, 1.0, 1.0]
            runs[(task, "weak", seed)] = [0.0, 0.0, 0.2]
            runs[(task, "mixed", seed)] = [0.0, 0.0, [1.0, 0.0, 1.0][seed - 1]]  # final: 1, 0, 1
            runs[(task, "other", seed)] = [0.0, 0.0, [0.0, 1.0, 0.0][seed - 1]]
    write_figure(tmp_path / "fig", runs)
    claim = lambda check: Claim("c", "fig", (check,), "")  # noqa: E731
    assert verdicts(tmp_path, claim(Better("strong", "weak")), claim(Better("weak", "strong")),
                    claim(Better("mixed", "other", "final")), claim(Better("strong", "absent"))) == \
        ["reproduced", "not reproduced", "inconclusive", "not run yet"]  # fmt: skip
    measured = claims_table(tmp_path, (claim(Better("mixed", "other", "final")),)).measured[0]
    assert measured.startswith("P(mixed > other) = 0.67 [") and "2 task(s), 6 vs 6 runs" in measured, measured
    assert "zero-width" not in measured  # said only where the CI has no width
    # restricted to some tasks
    only_a = claims_table(tmp_path, (claim(Better("strong", "weak", tasks=("a",))),)).measured[0]
    assert "1 task(s), 3 vs 3 runs" in only_a and only_a.endswith("; a 1.00"), only_a


def test_a_better_check_is_inconclusive_unless_its_ci_excludes_one_half(tmp_path):
    """Reproduced only when the CI lies above 0.5, refuted only when below: a point estimate of
    0.56 or 0.44 with a CI across 0.5 is inconclusive either way, never "partly"."""
    runs = {}
    for task in ("a", "b", "c", "d"):
        for seed in (1, 2, 3):
            runs[(task, "x", seed)] = [0.0, 0.5, [0.6, 0.2, 0.4][seed - 1]]
            runs[(task, "y", seed)] = [0.0, 0.5, [0.5, 0.3, 0.3][seed - 1]]
    write_figure(tmp_path / "fig", runs)
    table = claims_table(tmp_path, (Claim("c", "fig", (Better("x", "y", "final"),), ""),
                                    Claim("c", "fig", (Better("y", "x", "final"),), "")))  # fmt: skip
    assert list(table.verdict) == ["inconclusive", "inconclusive"], list(table.measured)
    p, low, high = (float(t) for t in table.measured[0].split("= ")[1].split(" on")[0].replace("[", "").replace("]", "").replace(",", "").split())
    assert p > 0.5 and low < 0.5 < high


def test_values_are_compared_only_at_one_scale(tmp_path):
    """`matched_values`: without measured spans, or with spans more than VALUE_SPAN_RATIO apart on
    a task, the comparison of two value priors is inconclusive, whatever P says."""
    runs = {}
    for task in ("a", "b"):
        for seed in (1, 2, 3):
            runs[(task, "oracle", seed)] = [0.0, 1.0, 1.0]
            runs[(task, "learned", seed)] = [0.0, 0.0, 0.0]
    values = {"oracle": "oracle@o/{task}", "learned": "vip-indomain"}
    write_figure(tmp_path / "fig", runs, values=values)
    claim = Claim("c", "fig", (Better("oracle", "learned", matched_values=True),), "")
    assert claims_table(tmp_path, (claim,)).measured[0].endswith("value scales not measured (value_quality.csv missing)")
    assert verdicts(tmp_path, claim) == ["inconclusive"]
    # a `priorzoo priors eval` table: the span is value_goal - value_start along the expert episodes
    quality = pd.DataFrame({"kind": "value", "task": ["a", "b", "a", "b"],
                            "spec": ["value=oracle@o/a", "value=oracle@o/b", "value=vip-indomain", "value=vip-indomain"],
                            "value_start": [0.0, 1.0, -3.5, -3.0], "value_goal": [10.0, 4.0, -0.2, -0.2]})  # fmt: skip
    quality.to_csv(tmp_path / "fig" / "value_quality.csv", index=False)
    measured = claims_table(tmp_path, (claim,)).measured[0]
    assert verdicts(tmp_path, claim) == ["inconclusive"] and "value scales differ on a: span 10.00" in measured
    quality.loc[0, "value_goal"] = 3.9  # within 1.25x of 3.3 on a; 3.0 vs 2.8 on b
    quality.to_csv(tmp_path / "fig" / "value_quality.csv", index=False)
    assert verdicts(tmp_path, claim) == ["reproduced"]


def test_the_differs_column_names_each_configuration_and_its_preset(tmp_path):
    runs = {("a", v, 1): [0.0, 1.0, 1.0] for v in ("tuned", "own", "baseline")}
    write_figure(tmp_path / "fig", runs, configs={"own": dict(alpha=3.0), "baseline": dict(method="drqv2")})
    differs = claims_table(tmp_path, (Claim("c", "fig", (Better("tuned", "baseline"), Better("own", "tuned")),
                                            "setup"),)).differs[0]  # fmt: skip
    assert differs.startswith("setup. tuned: preset `fac.cpu` (alpha 1, beta 1, + prior warm-up"), differs
    assert "baseline: preset `drqv2.cpu` (dense reward, lr 0.0003, 1 update / 1 step(s)" in differs
    assert "own: fac, no preset (alpha 3, beta 1, + prior warm-up" in differs
    assert f"`fac.cpu`: {get_method('fac').presets['cpu']['about']}" in differs  # where it was chosen
    assert "chosen by `priorzoo tune tuning`" in get_method("fac").presets["cpu"]["about"]


def test_the_differs_column_reads_the_current_runs_not_an_older_configuration(tmp_path):
    """A variant re-run at another configuration keeps its older run directories on disk (collect
    leaves them out of results.csv); the column describes the runs the table holds."""
    write_figure(tmp_path / "fig", {("a", "baseline", 1): [0.0, 1.0, 1.0]}, configs={"baseline": dict(method="drqv2")})
    older = make_config("drawer-close", obs="state", method="drqv2", priors=with_state_priors((), "drqv2"), seed=1,
                        frames=1000, preset="paper")  # fmt: skip
    stale = run_directory(tmp_path / "fig", "fig", "a", "baseline", 1, "r0000000")  # sorts before the current one
    stale.mkdir(parents=True)
    (stale / "config.json").write_text(older.dumps())
    differs = claims_table(tmp_path, (Claim("c", "fig", (Solves("baseline", 1),), "setup"),)).differs[0]
    assert "baseline: preset `drqv2.cpu`" in differs and "paper" not in differs, differs


def test_better_on_named_tasks_needs_each_of_them(tmp_path):
    runs = {}
    for seed in (1, 2, 3):
        runs[("easy", "x", seed)] = [0.0, 1.0, 1.0]
        runs[("easy", "y", seed)] = [0.0, 0.0, 0.0]
        runs[("hard", "x", seed)] = runs[("hard", "y", seed)] = [0.0, 0.0, 0.0]  # neither learns: a tie
    write_figure(tmp_path / "fig", runs)
    claim = lambda *tasks: Claim("c", "fig", (Better("x", "y", "final", tasks),), "")  # noqa: E731
    table = claims_table(tmp_path, (claim("hard", "easy"), claim("easy")))
    # the mean, 0.75 [0.75, 0.75], lies above 0.5, but the claim is about both tasks
    assert list(table.verdict) == ["partly", "reproduced"]
    assert table.measured[0] == ("P(x > y) = 0.75 [0.75, 0.75] on final (2 task(s), 6 vs 6 runs); zero-width CI: on "
                                 "each task every pair of runs compares alike, and runs are resampled within a task; "
                                 "easy 1.00, hard 0.50")  # fmt: skip


def test_solves_counts_tasks_held_at_100_percent(tmp_path):
    runs = {}
    for seed in (1, 2):
        runs[("a", "x", seed)] = [0.0, 1.0, 1.0]  # solved at 500 (held at 1000)
        runs[("b", "x", seed)] = [0.0, 0.0, 1.0]  # 100% at the last evaluation only: not solved
        runs[("c", "x", seed)] = [1.0, 0.5, 0.5]  # 100% once, then below 90%: not solved
        runs[("d", "x", seed)] = [1.0, 1.0, 1.0]  # solved at 0
    write_figure(tmp_path / "fig", runs)
    table = claims_table(tmp_path, tuple(Claim("c", "fig", (Solves("x", n),), "") for n in (2, 3, 5)))
    assert list(table.verdict) == ["reproduced", "partly", "not reproduced"]
    assert table.measured[0] == "x solves 2 of 4 task(s), median 0.25k frames (2 seed(s); claim: >= 2)"


def test_unfinished_runs_and_missing_figures_do_not_count(tmp_path):
    runs = {("a", "x", 1): [0.0, 1.0, 1.0], ("a", "y", 1): [0.0, 0.0]}  # y still running
    write_figure(tmp_path / "fig", runs)
    both = Claim("c", "fig", (Better("x", "y"), Solves("x", 1)), "")
    assert verdicts(tmp_path, both) == ["in progress"]  # one check met, the other not run yet: not settled
    assert verdicts(tmp_path, Claim("c", "fig", (Solves("x", 1),), "")) == ["reproduced"]
    assert verdicts(tmp_path, Claim("c", "nowhere", (Solves("x", 1),), "")) == ["not run yet"]


def test_the_shipped_claims_render_before_any_run(tmp_path):
    out = write_claims(tmp_path, tmp_path / "claims.md", "priorzoo claims")
    text = out.read_text()
    table = pd.read_csv(tmp_path / "claims.csv")
    assert len(table) >= 10 and set(table.verdict) == {"not run yet"}
    assert text.count("| **not run yet** |") == len(table) and "Rendered by `priorzoo claims`" in text
    for figure in ("fig2", "fig3", "fig5", "fig6"):
        assert f"[{figure}]({figure}/report/README.md)" in text


def test_cli_refuses_a_missing_reports_folder(tmp_path):
    res = run_cli("claims", "--reports", str(tmp_path / "nowhere"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines() == [f"error: --reports: '{tmp_path / 'nowhere'}' is not a directory"]
    res = run_cli("claims", "--reports", str(tmp_path))
    assert res.returncode == 0 and (tmp_path / "claims.md").is_file(), res.stderr[-2000:]


def test_a_figure_with_tasks_still_to_run_is_in_progress(tmp_path):
    """fig6's suite runs 8 tasks: one finished task neither refutes a claim about 6 solved tasks
    nor settles a comparison; a claim already met stays met."""
    runs = {("drawer-open", v, seed): [0.0, 1.0, 1.0] for v in ("x", "y") for seed in (1, 2)}
    write_figure(tmp_path / "fig6", runs)
    table = claims_table(tmp_path, (Claim("c", "fig6", (Solves("x", 6),), ""), Claim("c", "fig6", (Solves("x", 1),), ""),
                                    Claim("c", "fig6", (Better("x", "y"),), "")))  # fmt: skip
    assert list(table.verdict) == ["in progress", "reproduced", "in progress"]
    assert table.measured[0] == "x solves 1 of 1 task(s), median 0.5k frames (2 seed(s); claim: >= 6)"
    # restricted to the tasks that ran, a comparison is judged: equal runs, P = 0.5 [0.5, 0.5], include 0.5
    assert verdicts(tmp_path, Claim("c", "fig6", (Better("x", "y", tasks=("drawer-open",)),), "")) == ["inconclusive"]


def test_a_task_with_seeds_still_to_run_is_in_progress(tmp_path):
    """fig6's suite runs 3 seeds of each variant: a task solved on 1 seed may be unsolved by the
    other two, so it cannot make a `Solves` met, and a comparison with a task short of seeds is
    not settled. Tasks with all 3 seeds solved settle a `Solves` before the other tasks run."""
    x, y = "classifier error rates (learned value)", "no success prior (learned value)"
    runs = {}
    for task, seeds in (("drawer-open", 3), ("drawer-close", 3), ("door-open", 1)):
        for seed in range(1, seeds + 1):
            runs[(task, x, seed)] = [0.0, 1.0, 1.0]
            runs[(task, y, seed)] = [0.0, 0.0, 0.0]
    write_figure(tmp_path / "fig6", runs)
    claims = (Claim("c", "fig6", (Solves(x, 3),), ""), Claim("c", "fig6", (Solves(x, 2),), ""),
              Claim("c", "fig6", (Better(x, y, tasks=("drawer-open", "door-open")),), ""),
              Claim("c", "fig6", (Better(x, y, tasks=("drawer-open", "drawer-close")),), ""))  # fmt: skip
    table = claims_table(tmp_path, claims)
    assert list(table.verdict) == ["in progress", "reproduced", "in progress", "reproduced"], list(table.measured)
    assert table.measured[0].startswith(f"{x} solves 3 of 3 task(s)") and "(1-3 seed(s)" in table.measured[0]


def test_a_claim_with_some_checks_run_is_in_progress(tmp_path):
    """Of a claim's two comparisons only one has finished runs of both sides: started, not settled."""
    runs = {("drawer-open", v, seed): [0.0, 1.0, 1.0] for v in ("x", "y") for seed in (1, 2)}
    write_figure(tmp_path / "fig", runs)
    both = Claim("c", "fig", (Better("x", "y"), Better("y", "z")), "")
    assert verdicts(tmp_path, both, Claim("c", "fig", (Better("y", "z"),), "")) == ["in progress", "not run yet"]


def test_the_mechanisms_ablations_remove_one_prior_and_nothing_else():
    """Claims 4-6 are judged on fig3_mechanisms: each ablation's runs differ from FAC's only in the
    removed prior, and its FAC has no prior use beyond the paper's (no warm-up, gate or success
    imitation) that would go with that prior."""
    runs = {(r.task, r.variant, r.seed): r.config for r in expand(load_suite("fig3_mechanisms"), "cpu")}
    removed = {"no policy prior": "policy", "no value prior": "value", "no success prior": "success"}
    # what goes with each prior: the policy prior's one mechanism is the beta term, which its
    # removal zeroes; the value and success priors act through the reward alone
    goes_with = {"policy": ["agent.beta", "priors.policy"], "value": ["priors.value"], "success": ["priors.success"]}
    assert {v for _, v, _ in runs} == {"FAC", *removed}
    for (task, variant, seed), cfg in runs.items():
        full = runs[(task, "FAC", seed)]
        assert full.agent.beta == 1.0 and full.reward.source == "priors"
        assert not (cfg.agent.prior_warmup or cfg.agent.prior_gate or cfg.agent.success_bc), variant
        if variant in removed:
            kind = removed[variant]
            assert cfg.priors[kind].name == "none" and full.priors[kind].name != "none"
            assert [d.split(":")[0] for d in cfg.differences(full)] == goes_with[kind], (variant, task)
