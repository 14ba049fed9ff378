"""The training-free priors: discretization, noise, seeding, resume state, success error rates,
the scripted expert, the oracle value and the PriorSet."""

from __future__ import annotations

import copy
import json
import shutil

import numpy as np
import pytest

from priorzoo.envs import MetaWorldEnv
from priorzoo.errors import UsageError
from priorzoo.priors import PriorSet, build_prior, resolve_specs
from priorzoo.priors.policy import DEAD_ZONE, discretize


def test_dead_zone_rule_exactly():
    third = 1.0 / 3.0
    below = np.nextafter(third, 0.0)
    x = np.array([third, -third, below, -below, 0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 0.2, -0.2])
    want = np.array([1, -1, 0, 0, 0, 0, 1, -1, 1, -1, 0, 0], np.float32)
    out = discretize(x)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, want)
    assert DEAD_ZONE == third
    # float32 inputs (what the expert returns): the boundary rounds the same way
    x32 = np.array([third, -third, np.nextafter(np.float32(third), np.float32(0))], np.float32)
    np.testing.assert_array_equal(discretize(x32), [1, -1, 0])
    # shape is kept, every output is in {-1, 0, 1}
    r = np.random.default_rng(0).uniform(-1, 1, (50, 4))
    d = discretize(r)
    assert d.shape == (50, 4) and set(np.unique(d)) <= {-1.0, 0.0, 1.0}
    np.testing.assert_array_equal(d, np.where(np.abs(r) < third, 0, np.sign(r)))


def test_discretized_0_is_discretized_expert(task, states):
    expert = build_prior("policy=expert", task, 0)
    disc = build_prior("policy=discretized-0", task, 0)
    a = expert({"state": states})
    assert a.shape == (len(states), 4) and a.dtype == np.float32
    assert np.all(np.abs(a) <= 1)
    np.testing.assert_array_equal(disc({"state": states}), discretize(a))
    # default noise of `discretized` is 0 as well
    np.testing.assert_array_equal(build_prior("policy=discretized", task, 3)({"state": states}), discretize(a))


def repeat_calls(prior, states, n):
    return np.concatenate([prior({"state": states}) for _ in range(n)])


def test_discretized_100_is_uniform_noise(task, states):
    prior = build_prior("policy=discretized-100", task, 0)
    out = repeat_calls(prior, states, 40)  # 2560 x 4 draws
    assert out.dtype == np.float32
    assert out.min() >= -1 and out.max() <= 1
    assert abs(out.mean()) < 0.03
    assert abs(out.std() - 1 / np.sqrt(3)) < 0.02
    # continuous: almost never exactly a discretized value
    assert np.isin(out, [-1.0, 0.0, 1.0]).mean() < 0.001
    hist, _ = np.histogram(out, bins=4, range=(-1, 1))
    assert np.all(np.abs(hist / out.size - 0.25) < 0.02)


def test_discretized_50_replaces_about_half(task, states):
    clean = discretize(build_prior("policy=expert", task, 0)({"state": states}))
    prior = build_prior("policy=discretized-50", task, 0)
    n = 40
    out = repeat_calls(prior, states, n)
    replaced = np.any(out != np.tile(clean, (n, 1)), axis=1)
    assert abs(replaced.mean() - 0.5) < 0.05
    kept = out[~replaced]
    assert set(np.unique(kept)) <= {-1.0, 0.0, 1.0}
    # discretized-20 replaces about a fifth
    out20 = repeat_calls(build_prior("policy=discretized-20", task, 0), states, n)
    assert abs(np.any(out20 != np.tile(clean, (n, 1)), axis=1).mean() - 0.2) < 0.04


@pytest.mark.parametrize("spec", ["policy=discretized-50", "policy=gaussian-30", "success=noisy-20-20"])
def test_seeding(task, states, spec):
    obs = {"state": states, "success": (np.arange(len(states)) % 2).astype(np.float32)}
    a = [build_prior(spec, task, 1)(obs) for _ in range(2)]
    b = build_prior(spec, task, 2)(obs)
    np.testing.assert_array_equal(a[0], a[1])
    assert not np.array_equal(a[0], b)


@pytest.mark.parametrize("spec", ["policy=discretized-50", "policy=gaussian-30",
                                  "policy=gaussian-20:discretized-50", "success=noisy-20-20"])
def test_state_dict_restores_stream(task, states, spec):
    obs = {"state": states[:16], "success": (np.arange(16) % 2).astype(np.float32)}
    prior = build_prior(spec, task, 1)
    prior(obs)
    saved = copy.deepcopy(prior.state_dict())
    want = [prior(obs) for _ in range(3)]
    # into the same object ...
    prior.load_state_dict(copy.deepcopy(saved))
    for w in want:
        np.testing.assert_array_equal(prior(obs), w)
    # ... and into a fresh prior built with another seed (a resumed run)
    fresh = build_prior(spec, task, 99)
    fresh.load_state_dict(copy.deepcopy(saved))
    for w in want:
        np.testing.assert_array_equal(fresh(obs), w)


def test_nested_state_dict_holds_base(task, states):
    prior = build_prior("policy=gaussian-20:discretized-50", task, 1)
    state = prior.state_dict()
    assert "rng" in state and "rng" in state["base"]


def test_noisy_success_rates(task):
    n = 200_000
    truth = (np.arange(n) % 2).astype(np.float32)
    prior = build_prior("success=noisy-1.7-9.9", task, 0)
    pred = prior({"success": truth})
    assert pred.dtype == np.float32 and set(np.unique(pred)) <= {0.0, 1.0}
    fp = pred[truth == 0].mean()
    fn = 1 - pred[truth == 1].mean()
    assert abs(fp - 0.017) < 0.002, fp
    assert abs(fn - 0.099) < 0.004, fn
    # defaults are the paper's classifier
    pred = build_prior("success=noisy", task, 0)({"success": truth})
    assert abs(pred[truth == 0].mean() - 0.017) < 0.002
    assert abs(1 - pred[truth == 1].mean() - 0.099) < 0.004
    # 0/0 is the ground truth, 100/100 its negation
    np.testing.assert_array_equal(build_prior("success=noisy-0-0", task, 0)({"success": truth}), truth)
    np.testing.assert_array_equal(build_prior("success=noisy-100-100", task, 0)({"success": truth}), 1 - truth)


def test_env_success_is_ground_truth(task):
    truth = np.array([0, 1, 1, 0], np.float32)
    np.testing.assert_array_equal(build_prior("success=env", task, 0)({"success": truth}), truth)


def run_policy(env, prior, episode_seed):
    s = env.reset(episode_seed)
    steps, success = 0, []
    while not s.last:
        s = env.step(prior({"state": s.state[None]})[0])
        steps += 1
        success.append(s.success)
    return steps, success


@pytest.mark.parametrize("layout", ["random", "fixed"])
def test_expert_solves_drawer_close(task, layout):
    env = MetaWorldEnv(task, seed=3, layout=layout)
    expert = build_prior("policy=expert", task, 0)
    for ep in range(3):
        steps, success = run_policy(env, expert, ep)
        assert steps == env.steps_per_episode
        assert max(success) == 1.0, f"expert failed episode {ep}"
    env.close()


def test_random_policy_does_not_solve(task):
    """Control for the expert test: success is not trivially on."""
    env = MetaWorldEnv(task, seed=3)
    s = env.reset(0)
    assert s.success == 0.0
    succ = []
    while not s.last:
        s = env.step(np.zeros(4))
        succ.append(s.success)
    assert max(succ) == 0.0
    env.close()


def test_prior_set_with_a_prior_off(task, states):
    specs = resolve_specs(["policy=discretized", "value=none", "success=env"])
    assert PriorSet.needs(specs) == {"state", "success"}
    ps = PriorSet.build(specs, task, 0)
    assert ps.value is None and ps.policy is not None and ps.success is not None
    obs = {"state": states[:8], "success": np.array([0, 1] * 4, np.float32)}
    out = ps(obs)
    assert out["prior_action"].shape == (8, 4)
    np.testing.assert_array_equal(out["prior_value"], np.zeros(8))  # value switched off -> zeros
    np.testing.assert_array_equal(out["prior_success"], obs["success"])
    assert set(ps.state_dict()) == {"policy", "success", "weights"} and ps.weights == {}


def test_prior_set_all_off(task, states):
    specs = resolve_specs(defaults={"policy": "none", "value": "none", "success": "none"})
    ps = PriorSet.build(specs, task, 0)
    assert ps.items() == [] and PriorSet.needs(specs) == frozenset()
    out = ps({"state": states[:5]})
    for key, shape in (("prior_action", (5, 4)), ("prior_value", (5,)), ("prior_success", (5,))):
        assert out[key].shape == shape and not out[key].any()


# ---- the oracle value (reads the session's tiny trained run) ---------------------------------

def test_oracle_value(task, tiny_run):
    cfg, _, run = tiny_run
    prior = build_prior(f"value=oracle-5@{run}", task, 0)
    replay_states = np.concatenate([np.load(f)["state"] for f in sorted((run / "replay").glob("*.npz"))])
    v = prior({"state": replay_states})
    assert v.shape == (len(replay_states),) and v.dtype == np.float32
    assert v.min() == 0.0 and v.max() == pytest.approx(5.0)
    # 1st / 99th percentile calibration: ~1% clipped at each end
    assert 0.002 < (v == 0).mean() < 0.03 and 0.002 < (v >= 5 - 1e-6).mean() < 0.03
    # it is the agent's own min-Q, rescaled monotonically
    raw = prior.raw(replay_states)
    inside = (v > 0) & (v < 5)
    order = np.argsort(raw[inside])
    assert np.all(np.diff(v[inside][order]) >= -1e-5)


def test_oracle_value_wrong_task_or_dir(tiny_run, tmp_path):
    from priorzoo.tasks import get_task

    _, _, run = tiny_run
    with pytest.raises(UsageError, match="drawer-close"):
        build_prior(f"value=oracle@{run}", get_task("drawer-open"), 0)
    with pytest.raises(UsageError, match="not a run directory .*no config.json and no checkpoint.pt"):
        build_prior(f"value=oracle@{tmp_path}", get_task("drawer-close"), 0)
    finished = tmp_path / "committed"  # a run as the reports keep it: config and CSVs, no checkpoint
    finished.mkdir()
    shutil.copy(run / "config.json", finished)
    with pytest.raises(UsageError, match=r"not a run directory .*\(no checkpoint.pt\)$"):
        build_prior(f"value=oracle@{finished}", get_task("drawer-close"), 0)
    shutil.copy(run / "checkpoint.pt", finished)  # a bench's run after --drop-replay: nothing to calibrate on
    with pytest.raises(UsageError, match="needs the replay episodes of .*--drop-replay"):
        build_prior(f"value=oracle@{finished}", get_task("drawer-close"), 0)


def test_exported_oracle_is_the_run_s_oracle(task, tiny_run, tmp_path):
    """`priorzoo export-oracle` keeps the actor, critic and calibration: the same values as the
    run directory's oracle from ~1 MB of files; a mismatched weights file is refused in one line."""
    from conftest import run_cli
    from safetensors.torch import load_file, save_file

    _, _, run = tiny_run
    res = run_cli("export-oracle", str(run), "--out", str(tmp_path / "oracle"))
    assert res.returncode == 0, res.stderr[-2000:]
    assert sorted(p.name for p in (tmp_path / "oracle").iterdir()) == ["config.json", "oracle.json", "oracle.safetensors"]
    states = np.concatenate([np.load(f)["state"] for f in sorted((run / "replay").glob("*.npz"))])
    alone = build_prior(f"value=oracle-5@{run}", task, 0)({"state": states})
    exported = build_prior(f"value=oracle-5@{tmp_path / 'oracle'}", task, 0)({"state": states})
    np.testing.assert_array_equal(exported, alone)
    weights = load_file(str(tmp_path / "oracle" / "oracle.safetensors"))
    save_file({k: v for k, v in weights.items() if not k.startswith("critic.q2.")}, str(tmp_path / "oracle" / "oracle.safetensors"))
    with pytest.raises(UsageError, match="does not match its config") as e:
        build_prior(f"value=oracle@{tmp_path / 'oracle'}", task, 0)
    assert "\n" not in str(e.value) and "q2" in str(e.value)


def test_an_oracle_exported_at_a_span_rises_by_it(tmp_path):
    """`export-oracle --span S` (here of a committed exported oracle) moves the calibration so that
    the value meter measures a rise of S from start to goal; `--span-like` reads S from a quality
    table; a span the oracle cannot reach unclipped is refused in one line."""
    from conftest import ROOT, assert_cli_usage_error, run_cli, run_cli_here

    from priorzoo.priors.quality import evaluate_prior, save_rows

    source = ROOT / "reports" / "oracles" / "door-unlock"
    res = run_cli("export-oracle", str(source), "--out", str(tmp_path / "two"), "--span", "2")
    assert res.returncode == 0, res.stderr[-2000:]
    row = evaluate_prior(f"value=oracle@{tmp_path / 'two'}", "door-unlock", progress=False)
    assert row["value_goal"] - row["value_start"] == pytest.approx(2.0, abs=1e-3)
    save_rows(tmp_path / "q.csv", [{**row, "spec": "value=learned"}])
    res = run_cli("export-oracle", str(source), "--out", str(tmp_path / "like"), "--span-like", "value=learned",
                  "--quality", str(tmp_path / "q.csv"))  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads((tmp_path / "like" / "oracle.json").read_text())["span"] == pytest.approx(2.0, abs=1e-3)
    assert_cli_usage_error(run_cli_here("export-oracle", str(source), "--out", str(tmp_path / "big"), "--span", "50"),
                           "--span 50", "at most")  # fmt: skip
    assert_cli_usage_error(run_cli_here("export-oracle", str(source), "--out", str(tmp_path / "no"), "--span-like",
                                        "value=nosuch", "--quality", str(tmp_path / "q.csv")),
                           "value=nosuch", "value=learned")  # fmt: skip
    assert_cli_usage_error(run_cli_here("export-oracle", str(source), "--out", str(tmp_path / "no"), "--span-like",
                                        "value=learned", "--quality", str(tmp_path / "none.csv")),
                           "quality table", "none.csv", "not found")  # fmt: skip
    assert_cli_usage_error(run_cli_here("export-oracle", str(source), "--out", str(tmp_path / "no"), "--quality",
                                        str(tmp_path / "q.csv")), "--quality only with --span-like")  # fmt: skip
    assert not (tmp_path / "no").exists()
