"""The training loop: collect, update, evaluate, checkpoint, resume.

A run directory holds `config.json`, `eval.csv`, `train.csv`, `replay/` (one file per finished
episode) and `checkpoint.pt`. Evaluations and checkpoints happen at episode boundaries; every
evaluation is followed by a checkpoint that also holds all logged rows, and the CSVs are then
rewritten from it atomically. A run killed at any moment (SIGKILL included) resumes from its last
checkpoint: the work since then is redone exactly (every RNG is in the checkpoint and every
episode is seeded by its index), so the resumed run's results match an uninterrupted one.
Ctrl-C finishes the current episode, checkpoints and exits; a second Ctrl-C exits at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from priorzoo.agent import Agent, make_agent
from priorzoo.checks import writable_dir
from priorzoo.config import TrainConfig, check_device
from priorzoo.envs import ACTION_DIM, STATE_DIM, MetaWorldEnv, Step
from priorzoo.errors import UsageError
from priorzoo.files import atomic_write, save_torch, write_csv
from priorzoo.interrupts import StopRequest
from priorzoo.locks import DirLock
from priorzoo.methods import get_method
from priorzoo.priors import PriorSet, needs_of
from priorzoo.priors.base import KINDS, OBS_KEYS
from priorzoo.replay import Replay, stack_batches, stack_indices, transition_rewards
from priorzoo.rundir import CHECKPOINT, CONFIG, EVAL_CSV, REPLAY, TRAIN_CSV, Counters, episode_seed, obs_shape
from priorzoo.tasks import get_task
from priorzoo.tracking.loggers import Tracker, Tracking
from priorzoo.tracking.video import video_path, write_mp4

EVAL_FIELDS = ["frame", "step", "episode", "success_rate", "return", "wall_time"]
TRAIN_FIELDS = ["frame", "episode", "success", "return", "reward", "critic_loss", "q", "prior_gap", "prior_acts",
                "success_fp", "success_fn", "fps"]  # fmt: skip


def success_errors(ep: dict[str, np.ndarray], has_prior: bool) -> dict[str, float]:
    """Shares of the episode's rewarded steps (every step after the reset) on which the success
    prior says success and the env does not (`success_fp`), and the reverse (`success_fn`); NaN
    without a success prior. A learned classifier the agent exploits shows as a high
    `success_fp` while `success` stays at 0."""
    if not has_prior:
        return {"success_fp": float("nan"), "success_fn": float("nan")}
    env, prior = ep["success"][1:] > 0.5, ep["prior_success"][1:] > 0.5
    return {"success_fp": round(float(np.mean(prior & ~env)), 4), "success_fn": round(float(np.mean(env & ~prior)), 4)}


@dataclass
class Member:
    """One run of a group: everything of its own (the agent's networks are shared, member i's
    slice of them is this run's)."""

    cfg: TrainConfig
    out: Path
    label: str
    tracking: Tracking
    env: MetaWorldEnv
    priors: PriorSet | None = None
    replay: Replay | None = None
    c: Counters = field(default_factory=Counters)
    ckpt_frame: int = 0  # frame of the last checkpoint
    tracker: Tracker = field(default_factory=lambda: Tracker({}, {}))


class Trainer:
    """Trains one run, or a group of runs that differ only in their seed, in lockstep: every
    member steps its own env, keeps its own priors, replay, counters and run directory, and the
    agent updates all members at once (priorzoo.agent.group). A member's run directory is the same
    as if it had trained alone, and so are its results up to float rounding (README, "Grouped
    seeds")."""

    def __init__(self, cfgs: list[TrainConfig], outs: list[Path], progress: bool = True, bar: bool = True,
                 labels: list[str] | None = None, trackings: list[Tracking] | None = None,
                 stop: Callable[[], bool] | None = None, agent: Agent | None = None) -> None:  # fmt: skip
        """`agent`: a trained agent to evaluate only (priorzoo.evaluation): no priors or replay are
        built and nothing is written; its envs render, for videos."""
        if len(cfgs) != len(outs) or not cfgs:
            raise ValueError("a group needs one run directory per config, and at least one")
        self.cfg = cfg = cfgs[0]  # what the members share
        if any(dataclasses.replace(other, seed=cfg.seed) != cfg for other in cfgs[1:]):
            raise UsageError("runs trained as a group may differ only in their seed")
        self.show_progress, self.bar = progress, bar
        # a device this machine lacks fails here, before any env or prior exists
        self.device = check_device(cfg.agent.device, getattr(cfg.agent, "bf16", False))
        self.task = get_task(cfg.task)
        self.needs = PriorSet.needs(cfg.priors)
        labels = labels or [Path(o).name for o in outs]
        trackings = trackings or [Tracking() for _ in cfgs]
        self.members: list[Member] = []
        try:
            for c, out, label, tracking in zip(cfgs, outs, labels, trackings):
                if agent is None:  # a bad --out fails here, before any env or prior exists
                    writable_dir(Path(out), "run directory")
                env = MetaWorldEnv(self.task, c.seed, render=self.renders or c.video_every > 0 or agent is not None,
                                   action_repeat=c.action_repeat, image_size=c.image_size, layout=c.layout)  # fmt: skip
                m = Member(c, Path(out), label, tracking, env)
                self.members.append(m)
                if agent is not None:
                    continue
                m.priors = PriorSet.build(c.priors, self.task, c.seed, self.device)
                m.replay = Replay(self.fields(), env.steps_per_episode, c.replay_capacity,
                                  "frame" if c.obs == "pixels" else "state", c.frame_stack, c.nstep,
                                  c.discount, c.reward, c.seed)  # fmt: skip
        except BaseException:  # a bad checkpoint, Ctrl-C while loading: free the renderers now
            self.close()
            raise
        torch.manual_seed(cfg.seed)  # for a prior plugin that draws from torch's global generator
        # the method's agent, known here only through the `Agent` protocol (priorzoo.agent.base)
        self.agent: Agent = agent if agent is not None else make_agent(
            get_method(cfg.method).agent, cfg.agent, obs_shape(cfg), ACTION_DIM, seeds=tuple(c.seed for c in cfgs))
        # asked from outside to stop as a SIGINT would (a bench whose own process got the signal)
        self._stop_requested = stop or (lambda: False)

    @property
    def lead(self) -> Counters:
        """The counters every member shares (step, frame, episode, evals): the first member's."""
        return self.members[0].c

    @property
    def renders(self) -> bool:
        return self.cfg.obs == "pixels" or "frame" in self.needs

    def fields(self) -> dict:
        f = {"state": ((STATE_DIM,), np.float32), "action": ((ACTION_DIM,), np.float32),
             "env_reward": ((), np.float32), "success": ((), np.float32),
             "prior_action": ((ACTION_DIM,), np.float32), "prior_value": ((), np.float32),
             "prior_success": ((), np.float32)}  # fmt: skip
        if self.renders:
            f["frame"] = ((3, self.cfg.image_size, self.cfg.image_size), np.uint8)
        return f

    def close(self) -> None:
        for m in self.members:
            m.env.close()

    # ---- observations --------------------------------------------------------------------
    def agent_obs(self, frames: list[np.ndarray], s: Step) -> np.ndarray:
        if self.cfg.obs == "state":
            return s.state
        # the same frames the replay stacks for this step (the first repeated at the start)
        idx = stack_indices(np.array(len(frames) - 1), self.cfg.frame_stack)
        return np.concatenate([frames[i] for i in idx], axis=0)

    # ---- one episode of every member -------------------------------------------------------
    def run_episode(self, seeds: list[int], train: bool,
                    video: list[bool] | None = None) -> list[tuple[dict[str, np.ndarray], dict[str, float]]]:  # fmt: skip
        """One episode per member (member i's seeded by seeds[i]), in lockstep: one `act` and one
        `update` serve all members. Returns each member's (episode, metrics)."""
        members, video = self.members, video or [False] * len(self.members)
        if train:
            for m, seed in zip(members, seeds):
                m.priors.begin_episode(m.env, seed)
        # the agent acts on the policy prior (an extension): ask it at every step, and store
        # exactly what it answered; otherwise it runs once, batched, on the finished episode
        per_step = train and self.agent.acts_on_prior and members[0].priors.policy is not None
        # frames are for the priors (training only), a pixel agent and a video: a state agent's
        # other evaluation episodes render nothing
        render = [self.renders if train else (self.cfg.obs == "pixels" or v) for v in video]
        steps = [m.env.reset(seed, render=r) for m, seed, r in zip(members, seeds, render)]
        rows: list[list[dict]] = [[] for _ in members]
        frames: list[list[np.ndarray]] = [[] for _ in members]
        metrics: list[dict[str, float]] = [{} for _ in members]
        acted = np.zeros(len(members))  # steps that acted with the policy prior's action
        while True:
            for m, s, mrows, mframes in zip(members, steps, rows, frames):
                if s.frame is not None:
                    mframes.append(s.frame)
                row = {"state": s.state, "env_reward": s.reward, "success": s.success}
                if s.frame is not None:
                    row["frame"] = s.frame
                if per_step:
                    obs = {k: np.asarray(row[k])[None] for k in OBS_KEYS if k in row}
                    row["prior_action"] = m.priors(obs, kinds=("policy",))["prior_action"][0]
                mrows.append(row)
            if steps[0].last:  # the members' episodes have the same length: one task, one horizon
                break
            obs = np.stack([self.agent_obs(f, s) for f, s in zip(frames, steps)])
            prior = np.stack([r[-1]["prior_action"] for r in rows]) if per_step else None
            actions, on_prior = self.agent.act(obs, self.lead.step, eval_mode=not train, prior_action=prior)
            acted += on_prior
            if train:
                for m in members:
                    m.c.step += 1
                if self.lead.step * self.cfg.action_repeat >= self.cfg.num_seed_frames and \
                        self.lead.step % self.cfg.update_every_steps == 0:  # fmt: skip
                    batch = stack_batches([m.replay.sample(self.cfg.batch_size) for m in members])
                    metrics = self.agent.update(batch, self.lead.step)
            for i, m in enumerate(members):
                rows[i][-1]["action"] = actions[i]
                steps[i] = m.env.step(actions[i], render=render[i])
                if train:
                    m.c.frame += self.frames_of(len(rows[i]))
        return [self.finish_episode(m, r, f, {**mt, "prior_acts": float(a) / max(1, len(r) - 1)}, train, per_step, v)
                for m, r, f, mt, a, v in zip(members, rows, frames, metrics, acted, video)]  # fmt: skip

    def finish_episode(self, m: Member, rows: list[dict], frames: list[np.ndarray], metrics: dict, train: bool,
                       per_step: bool, video: bool) -> tuple[dict[str, np.ndarray], dict[str, float]]:  # fmt: skip
        rows[-1]["action"] = np.zeros(ACTION_DIM, np.float32)
        episode = {k: np.stack([np.asarray(r.get(k, 0.0), dtype) for r in rows])
                   for k, (_, dtype) in self.fields().items()}  # fmt: skip
        episode["action"] = np.stack([r["action"] for r in rows]).astype(np.float32)
        if video:
            episode["frame"] = np.stack(frames)
        if train:
            # Replay only samples finished episodes, so the priors nothing acted on see the whole
            # episode in one batch: one network call instead of one per step.
            kinds = ("value", "success") if per_step else KINDS
            episode.update(m.priors({k: episode[k] for k in OBS_KEYS if k in episode}, kinds=kinds))
        return episode, metrics

    def frames_of(self, steps_done: int) -> int:
        """Frames the last agent step took (the final one may repeat fewer times)."""
        return min(self.cfg.action_repeat, self.task.horizon - (steps_done - 1) * self.cfg.action_repeat)

    def eval_episodes(self, episodes: int,
                      film: Callable[[int, Member], Path | None]) -> list[tuple[list[float], list[float]]]:  # fmt: skip
        """Evaluation episodes 0 .. episodes-1 of every member (deterministic actor, seeded by
        split 1); episode i of member m is filmed into `film(i, m)` unless that is None. Returns
        each member's (successes, returns), one per episode."""
        scores: list[tuple[list[float], list[float]]] = [([], []) for _ in self.members]
        for i in range(episodes):
            # rendering consumes no RNG: results are the same either way
            paths = [film(i, m) for m in self.members]
            seeds = [episode_seed(m.cfg.seed, 1, i) for m in self.members]
            done = self.run_episode(seeds, False, [p is not None for p in paths])
            for (successes, returns), (ep, _), path in zip(scores, done, paths):
                if path is not None:
                    write_mp4(path, ep["frame"], ep["success"])
                successes.append(float(ep["success"].max()))
                returns.append(float(ep["env_reward"].sum()))
        return scores

    def evaluate(self) -> list[dict]:
        def film(i: int, m: Member) -> Path | None:
            return video_path(m.out, m.c.frame) if i == 0 and self.video_due(m) else None

        rows = []
        for m, (su, re) in zip(self.members, self.eval_episodes(self.cfg.eval_episodes, film)):
            m.c.evals += 1
            rows.append({"frame": m.c.frame, "step": m.c.step, "episode": m.c.episode,
                         "success_rate": float(np.mean(su)), "return": float(np.mean(re)),
                         "wall_time": round(m.c.wall_time, 2)})  # fmt: skip
            m.c.eval_rows.append(rows[-1])
        return rows

    def video_due(self, m: Member) -> bool:
        """The first episode of every `video_every`-th evaluation, and of the last, is filmed."""
        every = m.cfg.video_every
        return every > 0 and (m.c.evals % every == 0 or m.c.frame >= m.cfg.frames)

    # ---- the loop --------------------------------------------------------------------------
    def train(self) -> list[list[dict]]:
        """Train (or resume) every member to its frames; returns each member's evaluation rows."""
        try:
            with contextlib.ExitStack() as stack:
                for m in self.members:
                    stack.enter_context(DirLock(m.out, "training run"))
                for m in self.members:
                    self.check_config(m)
                if self.renders and self.cfg.obs == "state" and self.show_progress:  # after any usage error
                    readers = [str(s) for s in self.cfg.priors.values() if "frame" in needs_of(s)]
                    print(f"note: rendering {self.cfg.image_size}x{self.cfg.image_size} frames for "
                          f"{', '.join(readers)} (the agent itself sees the state)", file=sys.stderr)
                self.resume()
                for m in self.members:  # only once it resumes: a run that cannot keeps its config.json
                    atomic_write(m.out / CONFIG, m.cfg.dumps())
                    m.tracker = stack.enter_context(Tracker.open(m.tracking, m.out, m.cfg.to_dict(), m.c))
                return self._train()
        finally:  # free the GL contexts now: at interpreter exit their teardown prints EGL errors
            self.close()

    def _train(self) -> list[list[dict]]:
        bars = [Progress(m.cfg.frames, m.c.frame, self.show_progress, self.bar, m.label) for m in self.members]
        c, stopped = self.lead, False
        with StopRequest("interrupt: finishing this episode, then checkpointing (Ctrl-C again to quit now)") as stop_request:
            try:
                while True:
                    if c.frame >= c.evals * self.cfg.eval_every_frames or c.frame >= self.cfg.frames:
                        if not c.eval_rows or c.eval_rows[-1]["frame"] != c.frame:
                            for bar, row in zip(bars, self.evaluate()):
                                bar.eval(row)
                        self.checkpoint()
                    stopped = stop_request.asked or self._stop_requested()
                    if c.frame >= self.cfg.frames or stopped:
                        break
                    start, frame0 = time.perf_counter(), c.frame
                    seeds = [episode_seed(m.cfg.seed, 0, m.c.episode) for m in self.members]
                    done = self.run_episode(seeds, train=True)
                    elapsed = time.perf_counter() - start  # the group's: each member waited this long
                    for m, bar, (ep, metrics) in zip(self.members, bars, done):
                        m.replay.save_episode(m.out / REPLAY, m.c.episode, ep)
                        m.replay.add(ep)
                        m.c.episode += 1
                        m.c.wall_time += elapsed
                        m.c.train_rows.append(self.train_row(m, ep, metrics, (m.c.frame - frame0) / elapsed))
                        bar.update(m.c.frame)
                    if c.frame >= self.members[0].ckpt_frame + self.cfg.checkpoint_every_frames:
                        self.checkpoint()
            finally:
                for bar in bars:
                    bar.close()
        if stopped:
            self.checkpoint()
            raise KeyboardInterrupt
        return [m.c.eval_rows for m in self.members]

    def train_row(self, m: Member, ep: dict, metrics: dict, fps: float) -> dict:
        reward = float(np.sum(transition_rewards(ep, m.replay.reward)))
        return {"frame": m.c.frame, "episode": m.c.episode, "success": float(ep["success"].max()),
                "return": float(ep["env_reward"].sum()), "reward": round(reward, 4),
                **{k: round(metrics.get(k, float("nan")), 5) for k in ("critic_loss", "q", "prior_gap", "prior_acts")},
                **success_errors(ep, m.priors.success is not None), "fps": round(fps, 1)}  # fmt: skip

    # ---- run directory, checkpoint, resume ----------------------------------------------
    def check_config(self, m: Member) -> None:
        cfg_path = m.out / CONFIG
        if cfg_path.exists():
            old = TrainConfig.from_dict(json.loads(cfg_path.read_text()))
            diff = old.differences(m.cfg)
            if diff:
                raise UsageError(f"'{m.out}' holds a run with another config ({'; '.join(diff[:3])}); "
                                 "use a new --out or the same settings")

    def checkpoint(self) -> None:
        for i, m in enumerate(self.members):
            m.tracker.send(m.c.eval_rows, m.c.train_rows)  # before the checkpoint that records it as sent
            state = {
                "agent": self.agent.state_dict(i),
                "priors": m.priors.state_dict(),
                "replay_rng": m.replay.rng.bit_generator.state,
                "replay_episodes": m.replay.num_episodes,
                "torch_rng": self.agent.rng_state(i),
                "device": self.agent.device.type,  # what torch_rng is the state of
                "counters": m.c.__dict__,
            }
            save_torch(m.out / CHECKPOINT, state)
            m.ckpt_frame = m.c.frame
            write_csv(m.out / EVAL_CSV, EVAL_FIELDS, m.c.eval_rows)
            write_csv(m.out / TRAIN_CSV, TRAIN_FIELDS, m.c.train_rows)

    def resume(self) -> None:
        for i, m in enumerate(self.members):
            path = m.out / CHECKPOINT
            if not path.exists():
                continue
            state = torch.load(path, weights_only=True, map_location="cpu")
            # a CPU generator's state and a CUDA one's are different things; checkpoints from before
            # the device was recorded all come from CPUs (nothing had run on a GPU)
            saved, now = state.get("device", "cpu"), self.agent.device.type
            if saved != now:
                raise UsageError(f"'{m.out}' was trained on {saved} and cannot resume on {now}: their random "
                                 f"number generators differ; resume it with --device {saved}")  # fmt: skip
            self.agent.load_state_dict(state["agent"], i)
            try:
                m.priors.load_state_dict(state["priors"])
            except UsageError as e:
                raise UsageError(f"'{m.out}': {e}") from None
            count = state["replay_episodes"]
            if count and not m.replay.episode_path(m.out / REPLAY, count - 1).is_file():
                raise UsageError(f"'{m.out}' cannot continue from its checkpoint: its replay/ is gone (a bench "
                                 "run with --drop-replay deletes it once the run has finished); train it again "
                                 "in a new directory")  # fmt: skip
            m.replay.load_episodes(m.out / REPLAY, count)
            m.replay.rng.bit_generator.state = state["replay_rng"]
            self.agent.set_rng_state(state["torch_rng"], i)
            m.c = Counters(**state["counters"])
            m.ckpt_frame = m.c.frame
        if len({m.c.point for m in self.members}) > 1:
            at = ", ".join(f"frame {m.c.frame} after {m.c.evals} evaluation(s)" for m in self.members)
            raise UsageError(f"runs trained as a group must resume from the same point; these are at {at} "
                             "(train them alone)")


class Progress:
    """A rich progress bar on a terminal (unless `bar` is off); one line per evaluation otherwise."""

    def __init__(self, total: int, done: int, enabled: bool, bar: bool, name: str) -> None:
        self.total, self.name, self.bar, self.last = total, name, None, "-"
        self.start, self.done0 = time.perf_counter(), done
        if enabled and bar and sys.stderr.isatty():
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn
            from rich.progress import Progress as Bar

            self.bar = Bar(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                           TextColumn("{task.fields[fps]} frames/s  success {task.fields[success]}"),
                           TimeRemainingColumn(), transient=False)  # fmt: skip
            self.bar.start()
            self.id = self.bar.add_task(name, total=total, completed=done, fps="-", success="-")
        self.enabled = enabled

    def update(self, frame: int) -> None:
        if self.bar is not None:
            fps = (frame - self.done0) / max(time.perf_counter() - self.start, 1e-9)
            self.bar.update(self.id, completed=frame, fps=f"{fps:.0f}", success=self.last)

    def eval(self, row: dict) -> None:
        self.last = f"{row['success_rate']:.0%}"
        if self.bar is not None:
            self.bar.update(self.id, success=self.last)
        elif self.enabled:
            print(f"[{self.name}] frame {row['frame']}/{self.total}  success {self.last}  "
                  f"return {row['return']:.1f}", file=sys.stderr, flush=True)  # fmt: skip

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def train(cfg: TrainConfig, out: Path, progress: bool = True, bar: bool = True,
          label: str | None = None, tracking: Tracking | None = None) -> list[dict]:  # fmt: skip
    """Train (or resume) the run in `out`; returns its evaluation rows. `tracking`: loggers
    beyond the CSVs (priorzoo.tracking.loggers)."""
    return Trainer([cfg], [out], progress, bar, [label] if label else None, [tracking] if tracking else None).train()[0]


def train_group(cfgs: list[TrainConfig], outs: list[Path], progress: bool = True, bar: bool = True,
                labels: list[str] | None = None, trackings: list[Tracking] | None = None,
                stop: Callable[[], bool] | None = None) -> list[list[dict]]:  # fmt: skip
    """Train (or resume) runs that differ only in their seed side by side in this process (see
    `Trainer`); returns each run's evaluation rows. `stop`: polled after every episode; once true
    the group checkpoints and raises KeyboardInterrupt, as on Ctrl-C."""
    return Trainer(cfgs, outs, progress, bar, labels, trackings, stop).train()
