"""FAC's default priors are the learned ones shipped in priorzoo/shipped/, and a run with them stores
what each prior says about each stored observation (priors run once per finished episode)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from conftest import one_line_error, run_cli

from priorzoo.config import make_config
from priorzoo.envs import MetaWorldEnv
from priorzoo.errors import UsageError
from priorzoo.paths import SHIPPED_DIR
from priorzoo.priors import DEFAULT_SPECS, PriorSet, build_prior, resolve_specs, vip
from priorzoo.priors.registry import CHECKPOINTS_ENV, get_provider, source_of
from priorzoo.rundir import episode_seed
from priorzoo.tasks import get_task

TASK = "button-press-topdown"


def test_defaults_are_the_shipped_learned_priors():
    specs = resolve_specs()
    assert {k: s.name for k, s in specs.items()} == {"policy": "distilled", "value": "progress", "success": "env"}
    assert make_config(TASK, obs="state").to_dict()["priors"] == {k: f"{k}={v}" for k, v in DEFAULT_SPECS.items()}
    assert PriorSet.needs(specs) == {"frame", "success"}  # a state agent's run renders for them
    for kind in ("policy", "value"):
        path = source_of(specs[kind], get_provider(specs[kind]))
        assert path.parent == SHIPPED_DIR and (path / "model.safetensors").is_file()


def test_a_missing_shipped_checkpoint_is_a_one_line_error(tmp_path, monkeypatch):
    monkeypatch.setenv(CHECKPOINTS_ENV, str(tmp_path))
    specs = resolve_specs()  # validating reads nothing: the checkpoint is looked for where the priors are built
    with pytest.raises(UsageError, match=f"shipped checkpoint '{tmp_path}/distilled-cpu' is missing"):
        PriorSet.build(specs, get_task(TASK), 0)
    res = run_cli("train", "--task", TASK, "--obs", "state", "--frames", "100", "--out", str(tmp_path / "r"),
                  env={CHECKPOINTS_ENV: str(tmp_path)})  # fmt: skip
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines() == [
        f"error: prior 'policy=distilled': its shipped checkpoint '{tmp_path}/distilled-cpu' is missing; "
        f"give one as policy=distilled@PATH or @hf:ORG/NAME, or set {CHECKPOINTS_ENV}"]


def test_a_run_with_the_defaults_stores_every_prior_output(tmp_path):
    out, cache = tmp_path / "run", tmp_path / "cache"
    res = run_cli("train", "--task", TASK, "--obs", "state", "--frames", "350", "--seed", "3",
                  "--eval-every", "350", "--eval-episodes", "1", "--out", str(out),
                  "--set", "num_seed_frames=200", "--set", "batch_size=16", "--set", "hidden_dim=32",
                  timeout=300, env={vip.CACHE_ENV: str(cache)})  # fmt: skip
    assert res.returncode == 0, res.stderr
    task, specs = get_task(TASK), resolve_specs()
    policy, value = build_prior(specs["policy"], task, 3), build_prior(specs["value"], task, 3)
    keys = MetaWorldEnv(task, 3)  # goal_key reads the layout settings only: no rendering here
    files = sorted((out / "replay").glob("*.npz"))
    assert len(files) == 2
    for i, file in enumerate(files):
        with np.load(file) as ep:
            assert ep["frame"].shape == (89, 3, 84, 84)
            np.testing.assert_allclose(ep["prior_action"], policy({"frame": ep["frame"]}), atol=1e-5)
            np.testing.assert_array_equal(ep["prior_success"], ep["success"])
            # the value is -||phi(o) - phi(g)|| with the goal the run captured for this episode
            goal = vip.read_goal(cache / "goals" / f"{vip.goal_key(keys, episode_seed(3, 0, i))}.png", 84)
            value.goal = value.embed(goal[None])[0]
            np.testing.assert_allclose(ep["prior_value"], value({"frame": ep["frame"]}), atol=1e-4)
            assert np.ptp(ep["prior_value"]) > 0 and (ep["prior_value"] < 0).all()


def test_a_prior_set_resumes_only_with_the_checkpoint_weights_it_started_with(tmp_path):
    """A checkpoint retrained in place keeps every spec (and run_id) the same: the prior set's
    state records the weights it loaded, and a resume with other weights is refused."""
    from safetensors.torch import load_file, save_file

    from priorzoo.checkpoint import sha256
    from priorzoo.priors.registry import local_checkpoint
    from priorzoo.priors.spec import parse_spec

    ckpt = tmp_path / "vip"
    shutil.copytree(SHIPPED_DIR / "vip-indomain-cpu", ckpt)
    specs = resolve_specs([f"value=vip-indomain@{ckpt}", "policy=discretized-20:distilled"])
    assert local_checkpoint(specs["policy"]) == SHIPPED_DIR / "distilled-cpu"  # the base's shipped default
    for text in ("policy=expert", "value=none", "success=env", "value=vip-indomain@hf:org/name@v1"):
        assert local_checkpoint(parse_spec(text)) is None  # nothing local (a Hub source: pinned by commit)
    task = get_task(TASK)
    state = PriorSet.build(specs, task, 0).state_dict()
    assert state["weights"]["value"] == {"model.safetensors": sha256(ckpt / "model.safetensors")}
    assert set(state["weights"]) == {"policy", "value"}
    PriorSet.build(specs, task, 0).load_state_dict(state)  # the same weights: resumes
    weights = load_file(str(ckpt / "model.safetensors"))
    first = sorted(weights)[0]
    save_file({**weights, first: weights[first] + 1}, str(ckpt / "model.safetensors"))
    with pytest.raises(UsageError) as e:
        PriorSet.build(specs, task, 0).load_state_dict(state)
    one_line_error(e, "value prior's checkpoint has changed", "model.safetensors sha256", "new --out")
