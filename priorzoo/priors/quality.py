"""Prior quality meters: how good is a prior on its own, before any RL uses it?

The seed paper shows its priors' standalone success as horizontal lines (Fig. 2) and finds that
a result means little without them (FACTS.md). This module measures each kind of prior alone,
calling it exactly as the trainer does: built with `build_prior(spec, task, seed)`,
`prior.begin_episode(env, episode_seed)` before every `env.reset(episode_seed)`, batched
observation dicts with "state" and "success" always and "frame" only when the spec needs it
(frames are rendered only then).

Episodes are seeded by `rundir.episode_seed(seed, QUALITY_SPLIT, i)`: a split of their own (0 is
training, 1 evaluation), so every layout is reproducible and none is shared with a run's own
episodes. Episodes run the trainer's way: action repeat 2, the task's horizon, random layouts.

policy  Executed alone for N episodes. `success_rate`: fraction of episodes that succeed at any
        step; `first_success_step`: mean agent step of the first success over the successful
        episodes. On the states the prior visits, the scripted expert's action is computed too:
        `action_l2` is the mean per-step L2 distance between the two (clipped) actions,
        `action_abs` the mean per-dimension absolute difference.
value   Evaluated along scripted-expert episodes, each cut at its first success (the
        goal-reaching frame, included). `value_spearman`: Spearman rank correlation between the
        value and progress t/T, averaged over the successful episodes (a value constant along
        an episode counts 0: it ranks nothing); `value_goal_above_start`: fraction of them with
        V(goal-reaching frame) > V(start frame); `value_start` / `value_goal`: mean values there;
        `value_episodes`: how many successful expert episodes were used. Then along N noisy-expert
        episodes (the expert's action + Gaussian noise of std NOISY_STD, the distillation data's,
        so some fail), where no t/T exists: `value_noisy_spearman`, Spearman between the value
        and Meta-World's own dense reward (hand-designed and privileged: a yardstick here, never
        a prior) over all of them from their first step, each cut at its first success;
        `value_failed_spearman`, the same over those that never succeed; `value_failed_episodes`,
        how many.
success Compared with the environment's per-step ground truth on every observation (resets
        included) of N scripted-expert and N uniform-random-action episodes. Per source
        (`expert_`, `random_`) and pooled (no prefix): `frames`, `positives`, `negatives`,
        `false_pos`, `false_neg`, `fp_rate` = false_pos / negatives, `fn_rate` =
        false_neg / positives (NaN when the denominator is 0; random actions rarely succeed).

`evaluate_prior(spec, task)` gives one flat row; `quality_table(specs, tasks)` a DataFrame, and with
`csv=PATH` it resumes: rows already in the file (same spec, task, episodes, seed) are not redone.
`value_profile(spec, task)` gives the value along each of the value meter's expert episodes, to
see where a low value_spearman comes from.
Filming a policy prior's episode 0 again, rendered, is priorzoo.priors.filming.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import spearmanr

from priorzoo.checks import check_range, existing_file
from priorzoo.errors import UsageError
from priorzoo.files import atomic_write
from priorzoo.priors.base import Prior
from priorzoo.priors.registry import build_prior, needs_of, resolve_checkpoint, validate
from priorzoo.priors.spec import PriorSpec, parse_spec
from priorzoo.rundir import episode_seed
from priorzoo.tasks import Task, get_task

QUALITY_SPLIT = 2  # episode_seed split of the quality meters (0 = train, 1 = eval)
KEY = ["spec", "task", "episodes", "seed"]  # what identifies a row (resuming skips it)
BASE_COLUMNS = ["kind", *KEY]
POLICY_COLUMNS = ["success_rate", "first_success_step", "action_l2", "action_abs", "steps"]
VALUE_COLUMNS = ["value_spearman", "value_goal_above_start", "value_start", "value_goal", "value_episodes",
                 "value_noisy_spearman", "value_failed_spearman", "value_failed_episodes"]
NOISY_STD = 0.3  # the value meter's noisy-expert episodes: priorzoo distill data's default noise
_COUNTS = ["frames", "positives", "negatives", "false_pos", "false_neg"]
SUCCESS_COLUMNS = [
    f"{src}{name}" for src in ("", "expert_", "random_") for name in ("fp_rate", "fn_rate", *_COUNTS)
]
COLUMNS = BASE_COLUMNS + POLICY_COLUMNS + VALUE_COLUMNS + SUCCESS_COLUMNS + ["wall_s"]
INT_COLUMNS = {"episodes", "seed", "steps", "value_episodes", "value_failed_episodes",
               *(c for c in SUCCESS_COLUMNS if "rate" not in c)}
KIND_COLUMNS = {"policy": POLICY_COLUMNS, "value": VALUE_COLUMNS, "success": SUCCESS_COLUMNS}


@dataclass
class Episode:
    """One rollout: T+1 observations (reset included) and the T actions taken."""

    obs: dict[str, np.ndarray]  # "state" (T+1, 39), "success" (T+1,), "frame" (T+1, 3, H, W) if rendered
    actions: np.ndarray  # (T, 4) float32, as executed (clipped)
    rewards: np.ndarray  # (T+1,) the env's dense reward of the step into each observation (0 at reset)

    @property
    def success(self) -> np.ndarray:
        return self.obs["success"]

    def first_success(self) -> int | None:
        hits = np.flatnonzero(self.success > 0.5)
        return int(hits[0]) if len(hits) else None

    def head(self, n: int) -> dict[str, np.ndarray]:
        return {k: v[:n] for k, v in self.obs.items()}


# ---- public API ----------------------------------------------------------------------------
def evaluate_prior(
    spec: str | PriorSpec,
    task: str | Task,
    episodes: int = 20,
    seed: int = 0,
    *,
    envs: EnvCache | None = None,
    progress: bool = True,
) -> dict:
    """Measure one prior alone on one task; a flat dict: kind, spec, task, episodes, seed, the
    kind's metric columns (see the module docstring) and wall_s.

    Raises UsageError for a bad spec or task, `KIND=none`, or episodes < 1. `envs` lets callers
    evaluating several specs reuse one env per task (`quality_table` does); without it the
    function builds its own and closes it.
    """
    start = time.perf_counter()
    with _measured(spec, task, episodes, seed, envs) as (spec, task, env, prior, frames):
        label = f"{spec} on {task.name}"
        meter = {"policy": _policy_metrics, "value": _value_metrics, "success": _success_metrics}[spec.kind]
        metrics = meter(prior, env, task, episodes, seed, frames, _Progress(label, progress))
    row = {"kind": spec.kind, "spec": str(spec), "task": task.name, "episodes": episodes, "seed": seed,
           **metrics, "wall_s": round(time.perf_counter() - start, 2)}  # fmt: skip
    if progress:
        print(f"[quality] {label}: {_summary(row)}  ({row['wall_s']:.1f} s)", file=sys.stderr, flush=True)
    return row


def value_profile(
    spec: str | PriorSpec,
    task: str | Task,
    episodes: int = 20,
    seed: int = 0,
    points: int = 11,
    *,
    envs: EnvCache | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """Where along the way a value prior rises: the value meter's successful expert episodes (the
    same episodes as `evaluate_prior`'s value_spearman), one row each, with the value at `points`
    evenly spaced fractions of the way from reset (column "0") to the goal-reaching frame ("1"),
    linearly interpolated between steps. Columns: episode, steps, then the fractions."""
    spec = parse_spec(spec) if isinstance(spec, str) else spec
    if spec.kind != "value":
        raise UsageError(f"'{spec}' is a {spec.kind} prior; a profile is of a value prior (value=...)")
    check_range("--points", points, 2)
    with _measured(spec, task, episodes, seed, envs) as (spec, task, env, prior, frames):
        traces = _expert_values(prior, env, task, episodes, seed, frames, _Progress(f"{spec} on {task.name}", progress))
    fractions = np.linspace(0.0, 1.0, points)
    labels = [f"{f:g}" for f in fractions]
    rows = [{"episode": i, "steps": len(v) - 1, **dict(zip(labels, np.interp(fractions, np.linspace(0, 1, len(v)), v)))}
            for i, v in traces]  # fmt: skip
    return pd.DataFrame(rows, columns=["episode", "steps", *labels])


def quality_table(
    specs: Iterable[str],
    tasks: Iterable[str],
    episodes: int = 20,
    seed: int = 0,
    *,
    csv: str | Path | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """Every spec on every task (tasks outer, so each task's env is built once), as a DataFrame
    with COLUMNS. With `csv`, rows already there are reused and each new row is saved as soon as
    it is measured, so an interrupted table resumes where it stopped."""
    parsed = [parse_spec(s) for s in specs]
    for spec in parsed:  # all checked, their checkpoints found, before any work
        validate(spec)
        resolve_checkpoint(spec)
    specs = [str(s) for s in parsed]  # normalised
    tasks = [get_task(t).name for t in tasks]
    done = load_rows(csv) if csv is not None and Path(csv).exists() else pd.DataFrame(columns=COLUMNS)
    have = {tuple(str(r[k]) for k in KEY): r for r in done.to_dict("records")}
    rows = []
    with EnvCache(seed) as envs:
        for task in tasks:
            for spec in specs:
                key = (spec, task, str(episodes), str(seed))
                if key in have:
                    rows.append(have[key])
                    continue
                row = evaluate_prior(spec, task, episodes, seed, envs=envs, progress=progress)
                rows.append(row)
                if csv is not None:
                    save_rows(csv, [row])
            envs.release(task)
    return _frame(rows)


def load_rows(path: str | Path) -> pd.DataFrame:
    return _frame(pd.read_csv(path).to_dict("records"))


def value_spans(path: str | Path) -> pd.DataFrame:
    """Columns value (the spec), task, span (value_goal - value_start: the value's rise from start
    to goal along the meter's expert episodes) of the value rows of a quality table."""
    q = pd.read_csv(path)
    q = q[q.kind == "value"]
    return pd.DataFrame({"value": q.spec, "task": q.task, "span": q.value_goal - q.value_start})


def value_span(path: str | Path, spec: str, task: str) -> float:
    """The span of value prior `spec` on `task` in the quality table at `path` (a file a user named)."""
    spans = value_spans(existing_file(path, "quality table"))
    found = spans[(spans.value == spec) & (spans.task == task)].span
    if len(found) != 1 or not np.isfinite(found.iloc[0]):
        known = ", ".join(sorted(set(spans.value[spans.task == task]))) or "none"
        raise UsageError(f"'{path}' has no one span of {spec} on {task} (value priors measured there: {known})")
    return float(found.iloc[0])


def save_rows(path: str | Path, rows: Sequence[dict]) -> pd.DataFrame:
    """Merge rows into a CSV (a row with the same spec, task, episodes and seed is replaced),
    written atomically; returns the whole table."""
    path = Path(path)
    old = load_rows(path).to_dict("records") if path.exists() else []
    new_keys = {tuple(str(r[k]) for k in KEY) for r in rows}
    kept = [r for r in old if tuple(str(r[k]) for k in KEY) not in new_keys]
    table = _frame(kept + list(rows))
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: table.to_csv(tmp, index=False))
    return table


def markdown(table: pd.DataFrame, floatfmt: str = ".3g") -> str:
    """One Markdown table per kind, with that kind's columns only."""
    parts = []
    for kind in ("policy", "value", "success"):
        sub = table[table.kind == kind]
        if len(sub):
            cols = ["spec", "task", "episodes", *KIND_COLUMNS[kind]]
            if kind == "success":  # the full counts stay in the CSV
                cols = ["spec", "task", "episodes", "fp_rate", "fn_rate", "positives", "negatives",
                        "expert_fp_rate", "expert_fn_rate", "expert_positives", "expert_negatives",
                        "random_fp_rate", "random_fn_rate", "random_positives", "random_negatives"]  # fmt: skip
            sub = sub[cols].copy()
            for col in cols:
                if col in INT_COLUMNS:
                    sub[col] = sub[col].astype("Int64")
            parts.append(f"### {kind} priors\n\n" + sub.to_markdown(index=False, floatfmt=floatfmt))
    return "\n\n".join(parts) + "\n"


# ---- environments --------------------------------------------------------------------------
class EnvCache:
    """One env per task, reused across specs. A rendering env is built only for specs that read
    frames, and at most one exists at a time (several GL contexts in one process can draw into
    each other, FACTS.md): asking for another task's rendering env closes the previous one. A
    process that already holds its rendering env lends it with `borrowed`."""

    def __init__(self, seed: int, borrowed: Sequence = ()) -> None:
        """`borrowed`: envs built elsewhere (e.g. a process's one rendering env), used for their
        task and rendering mode and never closed here. They should be built with this seed."""
        self.seed = seed
        self._state: dict[str, object] = {}
        self._render: tuple[str, object] | None = None
        self._borrowed = {(env.task.name, env.renders): env for env in borrowed}

    def get(self, task: Task, render: bool):
        from priorzoo.envs import MetaWorldEnv

        if (task.name, render) in self._borrowed:
            return self._borrowed[(task.name, render)]
        if render:
            if self._render is None or self._render[0] != task.name:
                self._close_render()
                self._render = (task.name, MetaWorldEnv(task, self.seed, render=True, layout="random"))
            return self._render[1]
        if task.name not in self._state:
            self._state[task.name] = MetaWorldEnv(task, self.seed, render=False, layout="random")
        return self._state[task.name]

    def release(self, task: str) -> None:
        env = self._state.pop(task, None)
        if env is not None:
            env.close()
        if self._render is not None and self._render[0] == task:
            self._close_render()

    def _close_render(self) -> None:
        if self._render is not None:
            self._render[1].close()
            self._render = None

    def close(self) -> None:
        for name in list(self._state):
            self.release(name)
        self._close_render()

    def __enter__(self) -> EnvCache:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---- rollouts ------------------------------------------------------------------------------
def quality_seed(seed: int, index: int) -> int:
    return episode_seed(seed, QUALITY_SPLIT, index)


def prior_obs(state: np.ndarray, success: float, frame: np.ndarray | None) -> dict[str, np.ndarray]:
    """A batch of one observation, as the trainer builds it."""
    obs = {"state": state[None], "success": np.array([success], np.float32)}
    if frame is not None:
        obs["frame"] = frame[None]
    return obs


def rollout(env, ep_seed: int, act: Callable[[dict], np.ndarray], priors: Sequence[Prior], frames: bool) -> Episode:
    """One episode: every prior's `begin_episode` first, then `reset(ep_seed)`, then `act` on
    each observation batch until the horizon. Frames are kept only when `frames` is set."""
    for p in priors:
        p.begin_episode(env, ep_seed)
    s = env.reset(ep_seed)
    states, successes, images, actions, rewards = [s.state], [s.success], [s.frame], [], [s.reward]
    while not s.last:
        a = np.clip(np.asarray(act(prior_obs(s.state, s.success, s.frame if frames else None)), np.float32)
                    .reshape(-1), -1.0, 1.0)  # fmt: skip
        actions.append(a)
        s = env.step(a)
        states.append(s.state)
        successes.append(s.success)
        images.append(s.frame)
        rewards.append(s.reward)
    obs = {"state": np.stack(states).astype(np.float32), "success": np.asarray(successes, np.float32)}
    if frames:
        if images[0] is None:
            raise UsageError("this prior reads frames but the env was built without rendering")
        obs["frame"] = np.stack(images)
    return Episode(obs, np.stack(actions), np.asarray(rewards, np.float64))


def _expert(task: Task, seed: int) -> Prior:
    return build_prior("policy=expert", task, seed)


@contextmanager
def _measured(spec: str | PriorSpec, task: str | Task, episodes: int, seed: int, envs: EnvCache | None):
    """(spec, task, env, prior, whether it reads frames) for a measurement, checked first; the env
    comes from `envs`, or from a cache of its own that is closed afterwards."""
    spec = parse_spec(spec) if isinstance(spec, str) else spec
    task = get_task(task) if isinstance(task, str) else task
    validate(spec)
    if spec.name == "none":
        raise UsageError(f"'{spec}' is switched off: nothing to evaluate")
    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1 (got {episodes})")
    own = envs is None
    envs = envs or EnvCache(seed)
    try:
        frames = "frame" in needs_of(spec)
        env = envs.get(task, render=frames)
        yield spec, task, env, build_prior(spec, task, seed), frames
    finally:
        if own:
            envs.close()


# ---- the three meters --------------------------------------------------------------------
def _policy_metrics(prior, env, task, episodes, seed, frames, progress) -> dict:
    expert = _expert(task, seed)
    wins, first, l2, absdiff = [], [], [], []
    for i in range(episodes):
        ep = rollout(env, quality_seed(seed, i), lambda o: prior(o)[0], [prior], frames)
        hit = ep.first_success()
        wins.append(hit is not None)
        if hit is not None:
            first.append(hit)
        ref = np.clip(expert({"state": ep.obs["state"][:-1], "success": ep.success[:-1]}), -1.0, 1.0)
        diff = ep.actions - ref
        l2.append(np.linalg.norm(diff, axis=1))
        absdiff.append(np.abs(diff))
        progress(i + 1, episodes)
    return {"success_rate": float(np.mean(wins)), "first_success_step": _mean(first),
            "action_l2": float(np.concatenate(l2).mean()), "action_abs": float(np.concatenate(absdiff).mean()),
            "steps": int(sum(len(x) for x in l2))}  # fmt: skip


def _expert_episodes(env, task, episodes, seed, priors, frames, progress):
    """(episode index, observations from reset to its first success included) of each of the value
    meter's scripted-expert episodes that succeeds at step 2 or later (a ranking needs 3 points)."""
    expert = _expert(task, seed)
    for i in range(episodes):
        ep = rollout(env, quality_seed(seed, i), lambda o: expert(o)[0], [*priors, expert], frames)
        hit = ep.first_success()
        progress(i + 1, episodes)
        if hit is not None and hit >= 2:
            yield i, ep.head(hit + 1)


def _expert_values(prior, env, task, episodes, seed, frames, progress) -> list[tuple[int, np.ndarray]]:
    """(episode index, the value at each step) along the value meter's expert episodes."""
    return [(i, np.asarray(prior(obs), np.float64).reshape(-1))
            for i, obs in _expert_episodes(env, task, episodes, seed, [prior], frames, progress)]  # fmt: skip


def expert_states(task: str | Task, episodes: int = 20, seed: int = 0) -> list[np.ndarray]:
    """The states (T_i + 1, 39) of the value meter's expert episodes (those `evaluate_prior`'s
    value_spearman uses), render-free: for calibrating a state value on the same episodes."""
    task = get_task(task) if isinstance(task, str) else task
    with EnvCache(seed) as envs:
        env = envs.get(task, render=False)
        return [obs["state"] for _, obs in _expert_episodes(env, task, episodes, seed, [], False, lambda *_: None)]


def _noisy_values(prior, env, task, episodes, seed, frames, progress) -> list[tuple[bool, np.ndarray, np.ndarray]]:
    """(succeeded, value, env reward) along each noisy-expert episode, cut at its first success."""
    expert = _expert(task, seed)
    traces = []
    for i in range(episodes):
        rng = np.random.default_rng([seed, QUALITY_SPLIT, i, 2])
        act = lambda o, rng=rng: expert(o)[0] + rng.normal(0.0, NOISY_STD, 4)  # noqa: E731
        ep = rollout(env, quality_seed(seed, i), act, [prior, expert], frames)
        hit = ep.first_success()
        end = len(ep.rewards) if hit is None else hit + 1
        traces.append((hit is not None, np.asarray(prior(ep.head(end)), np.float64).reshape(-1), ep.rewards[:end]))
        progress(episodes + i + 1, 2 * episodes)
    return traces


def _value_metrics(prior, env, task, episodes, seed, frames, progress) -> dict:
    def half(done: int, total: int) -> None:  # the expert episodes are the first half of the work
        progress(done, 2 * total)

    values = [v for _, v in _expert_values(prior, env, task, episodes, seed, frames, half)]
    noisy = _noisy_values(prior, env, task, episodes, seed, frames, progress)
    failed = [(v, r) for won, v, r in noisy if not won]
    return {"value_spearman": _mean([_spearman(v, np.arange(len(v)) / (len(v) - 1)) for v in values]),
            "value_goal_above_start": _mean([v[-1] > v[0] for v in values]),
            "value_start": _mean([v[0] for v in values]), "value_goal": _mean([v[-1] for v in values]),
            "value_episodes": len(values),
            # from step 1: a reset has no reward of its own
            "value_noisy_spearman": _mean([_spearman(v[1:], r[1:]) for _, v, r in noisy if len(v) >= 4]),
            "value_failed_spearman": _mean([_spearman(v[1:], r[1:]) for v, r in failed]),
            "value_failed_episodes": len(failed)}  # fmt: skip


def _success_metrics(prior, env, task, episodes, seed, frames, progress) -> dict:
    expert = _expert(task, seed)
    counts = {src: dict.fromkeys(_COUNTS, 0) for src in ("expert", "random")}
    for src in ("expert", "random"):
        for i in range(episodes):
            if src == "expert":
                act = lambda o: expert(o)[0]  # noqa: E731
            else:
                rng = np.random.default_rng([seed, QUALITY_SPLIT, i, 1])
                act = lambda o, rng=rng: rng.uniform(-1.0, 1.0, 4)  # noqa: E731
            ep = rollout(env, quality_seed(seed, i), act, [prior, expert], frames)
            pred = np.asarray(prior(ep.obs)).reshape(-1) > 0.5
            truth = ep.success > 0.5
            c = counts[src]
            c["frames"] += len(truth)
            c["positives"] += int(truth.sum())
            c["negatives"] += int((~truth).sum())
            c["false_pos"] += int((pred & ~truth).sum())
            c["false_neg"] += int((~pred & truth).sum())
            progress(i + 1 + (episodes if src == "random" else 0), 2 * episodes)
    pooled = {k: counts["expert"][k] + counts["random"][k] for k in _COUNTS}
    out = {}
    for prefix, c in (("", pooled), ("expert_", counts["expert"]), ("random_", counts["random"])):
        out[f"{prefix}fp_rate"] = _ratio(c["false_pos"], c["negatives"])
        out[f"{prefix}fn_rate"] = _ratio(c["false_neg"], c["positives"])
        out.update({f"{prefix}{k}": c[k] for k in _COUNTS})
    return out


# ---- helpers -------------------------------------------------------------------------------
def _spearman(values: np.ndarray, progress: np.ndarray) -> float:
    if np.ptp(values) == 0 or not np.all(np.isfinite(values)):
        return 0.0 if np.all(np.isfinite(values)) else float("nan")
    return float(spearmanr(values, progress).statistic)


def _mean(xs) -> float:
    return float(np.mean(xs)) if len(xs) else float("nan")


def _ratio(a: int, b: int) -> float:
    return a / b if b else float("nan")


def _frame(rows: Sequence[dict]) -> pd.DataFrame:
    table = pd.DataFrame(list(rows), columns=COLUMNS)
    for col in ("episodes", "seed"):
        table[col] = table[col].astype(int)
    return table


def _summary(row: dict) -> str:
    if row["kind"] == "policy":
        return f"success {row['success_rate']:.2f}  L2 to expert {row['action_l2']:.3f}"
    if row["kind"] == "value":
        return f"spearman {row['value_spearman']:.3f}  goal > start {row['value_goal_above_start']:.2f}"
    return f"FP {row['fp_rate']:.3f}  FN {row['fn_rate']:.3f}  ({row['positives']} pos, {row['negatives']} neg)"


class _Progress:
    """An episode counter on stderr, overwritten in place on a terminal, silent otherwise."""

    def __init__(self, label: str, enabled: bool) -> None:
        self.label, self.enabled = label, enabled and sys.stderr.isatty()

    def __call__(self, done: int, total: int) -> None:
        if self.enabled:
            end = "\r" if done < total else "\r\033[K"
            print(f"[quality] {self.label}: episode {done}/{total}", end=end, file=sys.stderr, flush=True)
