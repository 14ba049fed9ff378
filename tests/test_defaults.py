"""FAC's default priors are the learned ones shipped in priorzoo/shipped/, and a run with them stores
what each prior says about each stored observation (priors run once per finished episode)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import run_cli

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
    assert {k: s.name for k, s in specs.items()} == {"policy": "distilled", "value": "vip-indomain", "success": "env"}
    assert make_config(TASK, obs="state").priors == {k: f"{k}={v}" for k, v in DEFAULT_SPECS.items()}
    assert PriorSet.needs(specs) == {"frame", "success"}  # a state agent's run renders for them
    for kind in ("policy", "value"):
        path = source_of(specs[kind], get_provider(specs[kind]))
        assert path.parent == SHIPPED_DIR and (path / "model.safetensors").is_file()


def test_a_missing_shipped_checkpoint_is_a_one_line_error(tmp_path, monkeypatch):
    monkeypatch.setenv(CHECKPOINTS_ENV, str(tmp_path))
    with pytest.raises(UsageError, match=f"shipped checkpoint '{tmp_path}/distilled-cpu' is missing"):
        resolve_specs()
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
