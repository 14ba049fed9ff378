"""The tuning split: a tuning suite refuses what would break the protocol, its fixed rule picks
the winner (ties to the first listed, nothing before every run has finished), and a winner
written as a preset rebuilds the winning runs' configuration exactly."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pandas as pd
import pytest
from conftest import assert_cli_usage_error, run_cli

from priorzoo.bench.suite import expand, load_suite
from priorzoo.bench.tuning import TUNING_SCALE, preset_tables, write_selection
from priorzoo.config import make_config
from priorzoo.errors import UsageError
from priorzoo.methods import PRESETS, get_method, load_presets
from priorzoo.paths import SOURCE_ROOT
from priorzoo.tasks import get_task

FAC_A = 'name = "fac a"\npreset = "paper"\nalpha = 1.0\n'
FAC_B = 'name = "fac b"\npreset = "paper"\ntrain = { lr = 3e-4, update_every_steps = 1, prior_gate = true }\n'
DRQ_A = 'name = "drq a"\nmethod = "drqv2"\npreset = "paper"\n'
DRQ_B = 'name = "drq b"\nmethod = "drqv2"\npreset = "paper"\ntrain = { batch_size = 512, std_steps = 10000 }\n'
CHOOSE = '"fac.cpu" = ["fac a", "fac b"]\n"drqv2.cpu" = ["drq a", "drq b"]\n'


def tuning_toml(variants=(FAC_A, FAC_B, DRQ_A, DRQ_B), tasks=("lever-pull", "plate-slide"), choose=CHOOSE,
                rule="auc") -> str:  # fmt: skip
    text = ('name = "tiny-tuning"\ndescription = "test"\n[scales.cpu]\nobs = "state"\nframes = 1000\nseeds = 2\n'
            f"tasks = {json.dumps(list(tasks))}\neval_every = 500\n"
            '[defaults]\npriors = ["policy=discretized", "value=goal-distance", "success=env"]\n'
            f'[tuning]\nrule = "{rule}"\n[tuning.choose]\n{choose}')  # fmt: skip
    return text + "".join(f"[[variants]]\n{v}" for v in variants)


def write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "t.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("text, words", [
    (tuning_toml(tasks=("lever-pull", "hammer")), ["evaluation task 'hammer'", "outside the paper's eight"]),
    (tuning_toml(variants=(FAC_A, FAC_B, DRQ_A)), ["unequal budgets", "fac 2", "drqv2 1"]),
    (tuning_toml(variants=(FAC_A.replace('preset = "paper"\n', ""), FAC_B, DRQ_A, DRQ_B)),
     ["variant 'fac a'", "preset it starts from"]),
    (tuning_toml(variants=(FAC_A + "seeds = 1\n", FAC_B, DRQ_A, DRQ_B)), ["'fac a'", "same budget"]),
    (tuning_toml(choose='"fac.cpu" = ["fac a", "drq a"]\n'), ["'fac.cpu'", "'drq a' runs another method"]),
    (tuning_toml(choose='"fac" = ["fac a"]\n'), ["'fac'", "METHOD.PRESET"]),
    (tuning_toml(choose='"fac.cpu" = ["fac c"]\n'), ["unknown variant 'fac c'"]),
    (tuning_toml(rule="best"), ["tuning rule 'best'", "auc"]),
])  # fmt: skip
def test_a_tuning_suite_refuses_what_breaks_the_protocol(tmp_path, text, words):
    with pytest.raises(UsageError) as e:
        load_suite(write(tmp_path, text))
    for w in words:
        assert w in str(e.value), str(e.value)


def test_the_shipped_tuning_suite_keeps_the_protocol():
    suite = load_suite("tuning")
    tasks = suite.scales[TUNING_SCALE].tasks
    assert len(tasks) >= 4 and not any(get_task(t).paper for t in tasks)
    assert set(tasks) <= {"door-close", "lever-pull", "plate-slide", "handle-pull", "sweep-into", "pick-place"}
    assert suite.scales[TUNING_SCALE].seeds == 2 and suite.scales[TUNING_SCALE].frames == 100_000
    per_method = pd.Series([v.method for v in suite.variants]).value_counts()
    assert set(per_method.index) == {"fac", "drqv2", "drqv2-success"} and per_method.nunique() == 1
    assert {"fac.cpu", "drqv2.cpu", "drqv2-success.cpu", "fac.mechanisms"} <= set(suite.tuning.choose)
    # the paper-mechanisms preset is chosen among FAC variants with none of the three extensions
    for name in suite.tuning.choose["fac.mechanisms"]:
        agent = next(r.config.agent for r in expand(suite, TUNING_SCALE) if r.variant == name)
        assert (agent.prior_warmup, agent.prior_gate, agent.success_bc, agent.q_norm) == (False, False, 0.0, 0.0)


def fake_runs(out: Path, runs, success) -> None:
    """Run directories as a bench leaves them, with `success(variant, task, seed, frame)` as the curve."""
    for r in runs:
        d = r.directory(out)
        d.mkdir(parents=True)
        (d / "config.json").write_text(r.config.dumps())
        (d / "run.json").write_text(json.dumps({"suite": r.suite, "task": r.task, "variant": r.variant,
                                                "seed": r.seed, "run_id": r.run_id}))  # fmt: skip
        frames = [f for f in (0, 500, 1000) if success(r.variant, r.task, r.seed, f) is not None]
        pd.DataFrame({"frame": frames, "step": frames, "episode": 0,
                      "success_rate": [success(r.variant, r.task, r.seed, f) for f in frames],
                      "return": 0.0, "wall_time": 0.0}).to_csv(d / "eval.csv", index=False)  # fmt: skip


def test_the_rule_picks_the_highest_mean_auc_and_the_first_of_equals(tmp_path):
    suite = load_suite(write(tmp_path, tuning_toml()))
    runs = expand(suite, TUNING_SCALE)
    # fac b: better final success but a lower area under the curve (it learns late); drq a = drq b
    curves = {"fac a": {500: 0.6, 1000: 0.6}, "fac b": {500: 0.0, 1000: 1.0},
              "drq a": {500: 0.5, 1000: 0.5}, "drq b": {500: 0.5, 1000: 0.5}}  # fmt: skip
    fake_runs(tmp_path / "out", runs, lambda v, t, s, f: 0.0 if f == 0 else curves[v][f])
    choices = {c.key: c for c in write_selection(tmp_path / "out", suite, runs)}
    assert choices["fac.cpu"].winner == "fac a"  # mean AUC 0.6 > 0.5 (frame 0 is not scored)
    assert choices["drqv2.cpu"].winner == "drq a"  # equal: the one listed first
    scores = pd.read_csv(tmp_path / "out" / "selection.csv")
    assert len(scores) == len(runs) and scores.finished.all()
    assert scores[scores.variant == "fac b"].auc.eq(0.5).all() and scores[scores.variant == "fac b"].final.eq(1).all()
    md = (tmp_path / "out" / "selection.md").read_text()
    assert "## `fac.cpu`: **fac a**" in md and "lever-pull, plate-slide (none of the paper's eight)" in md
    winners = tomllib.loads((tmp_path / "out" / "winners.toml").read_text())
    about = f"chosen by `priorzoo tune tiny-tuning` on lever-pull, plate-slide ({tmp_path / 'out'}/)"
    assert winners == {"fac": {"cpu": {"about": f"'fac a', {about}", "reward": {"alpha": 1.0}}},
                       "drqv2": {"cpu": {"about": f"'drq a', {about}"}}}  # fmt: skip


def test_no_winner_before_every_run_has_finished(tmp_path):
    suite = load_suite(write(tmp_path, tuning_toml()))
    runs = expand(suite, TUNING_SCALE)
    # one run of "fac b" stopped at 500 frames (it would have won); the drqv2 runs all finished
    fake_runs(tmp_path / "out", runs, lambda v, t, s, f: None if (v, t, s, f) == ("fac b", "plate-slide", 2, 1000)
              else float(v == "fac b"))  # fmt: skip
    choices = {c.key: c for c in write_selection(tmp_path / "out", suite, runs)}
    assert choices["fac.cpu"].winner is None and choices["drqv2.cpu"].winner == "drq a"
    md = (tmp_path / "out" / "selection.md").read_text()
    assert "## `fac.cpu`: not chosen yet" in md and "1 of 8 runs have not finished" in md
    # the stopped run is scored as a commit of the finished runs would score it: not at all
    scores = pd.read_csv(tmp_path / "out" / "selection.csv").set_index(["variant", "task", "seed"])
    stopped = scores.loc[("fac b", "plate-slide", 2)]
    assert stopped.frame == -1 and not stopped.finished and pd.isna(stopped.auc) and pd.isna(stopped.final)
    assert set(tomllib.loads((tmp_path / "out" / "winners.toml").read_text())) == {"drqv2"}


def test_a_winner_as_a_preset_rebuilds_its_runs(tmp_path, monkeypatch):
    """The preset a winner becomes (its tables in presets.toml's format) gives exactly the runs'
    configuration when a user runs the method with that preset and nothing else."""
    from priorzoo.bench.tuning import presets_toml

    suite = load_suite(write(tmp_path, tuning_toml()))
    for variant in suite.variants:
        tables = preset_tables(variant)
        parsed, _ = load_presets(presets_toml({f"{variant.method}.tuned": tables}))
        method = get_method(variant.method)
        monkeypatch.setitem(method.presets, "tuned", parsed[variant.method]["tuned"])
        run = next(r for r in expand(suite, TUNING_SCALE) if r.variant == variant.name)
        priors = tuple(run.config.priors.values()) if method.takes_priors else ()
        rebuilt = make_config(run.task, obs="state", method=variant.method, priors=priors, preset="tuned",
                              seed=run.seed, frames=run.config.frames, eval_every_frames=500,
                              checkpoint_every_frames=500)  # fmt: skip
        assert rebuilt.differences(run.config) == [], variant.name


def test_the_presets_file_holds_the_tuning_winners():
    """Once reports/tuning/ has chosen a preset, presets.toml holds exactly that winner."""
    winners_file = SOURCE_ROOT / "reports" / "tuning" / "winners.toml"
    winners = tomllib.loads(winners_file.read_text()) if winners_file.is_file() else {}
    for method, presets in winners.items():
        for name, tables in presets.items():
            assert PRESETS[method][name] == tables, f"{method}.{name}"


def test_tune_cli_refuses_a_suite_without_tuning_table(tmp_path):
    res = run_cli("tune", "fig3", "--out", str(tmp_path / "t"))
    assert_cli_usage_error(res, "suite 'fig3' has no [tuning] table")
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("text, defaults, words", [
    ("[m.cpu]\nagent = { lr = 3e-4, lrr = 1 }\n", {}, ["unknown agent setting 'lrr'", "preset 'm-test.cpu'"]),
    ("[m.cpu]\nagnet = { lr = 3e-4 }\n", {}, ["unknown preset table 'agnet'", "accepted: agent, reward, run"]),
    ("[m.cpu]\nreward = { alpah = 1.0 }\n", {}, ["unknown reward setting 'alpah'"]),
    ("[m.cpu]\n", {"state": "cpv"}, ["unknown preset 'cpv'", "the state default of method 'm-test'"]),
])  # fmt: skip
def test_a_mistake_in_the_presets_file_is_refused_at_registration(text, defaults, words):
    from priorzoo.methods import METHODS, NO_PRIORS, Method, register_method
    from priorzoo.replay import RewardConfig

    presets, _ = load_presets(text)
    with pytest.raises(UsageError) as e:
        register_method(Method("m-test", "drqv2", "test", NO_PRIORS, RewardConfig("dense"), presets=presets["m"],
                               default_preset=defaults))  # fmt: skip
    for w in words:
        assert w in str(e.value), str(e.value)
    assert "m-test" not in METHODS


def test_select_only_scores_what_has_finished_and_trains_nothing(tmp_path):
    path = write(tmp_path, tuning_toml())
    res = run_cli("tune", path, "--out", str(tmp_path / "none"), "--select-only")
    assert_cli_usage_error(res, "--select-only", "is not a tuning directory")
    suite = load_suite(path)
    runs = expand(suite, TUNING_SCALE)
    fake_runs(tmp_path / "out", runs, lambda v, t, s, f: 0.5)
    res = run_cli("tune", path, "--out", str(tmp_path / "out"), "--select-only")
    assert res.returncode == 0, res.stderr[-2000:]
    assert "fac.cpu: fac a" in res.stdout and "drqv2.cpu: drq a" in res.stdout  # all equal: the first listed
    assert not list((tmp_path / "out").glob("**/checkpoint.pt"))  # nothing trained
