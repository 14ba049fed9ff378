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

import json
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from priorzoo.agent import Agent, make_agent
from priorzoo.checks import writable_dir
from priorzoo.config import TrainConfig
from priorzoo.envs import ACTION_DIM, STATE_DIM, MetaWorldEnv, Step
from priorzoo.errors import UsageError
from priorzoo.files import atomic_write, write_csv
from priorzoo.locks import DirLock
from priorzoo.methods import get_method
from priorzoo.priors import PriorSet, needs_of
from priorzoo.priors.base import KINDS, OBS_KEYS
from priorzoo.replay import Replay, stack_indices, transition_rewards
from priorzoo.rundir import CHECKPOINT, CONFIG, EVAL_CSV, REPLAY, TRAIN_CSV, episode_seed, obs_shape
from priorzoo.tasks import get_task
from priorzoo.tracking.loggers import Tracker, Tracking
from priorzoo.tracking.video import write_mp4

EVAL_FIELDS = ["frame", "step", "episode", "success_rate", "return", "wall_time"]
TRAIN_FIELDS = ["frame", "episode", "success", "return", "reward", "critic_loss", "q", "prior_gap", "prior_acts",
                "fps"]  # fmt: skip


@dataclass
class Counters:
    step: int = 0  # agent steps
    frame: int = 0  # environment steps
    episode: int = 0  # training episodes finished
    evals: int = 0  # evaluations done
    wall_time: float = 0.0  # seconds of training, summed over resumes
    eval_rows: list[dict] = field(default_factory=list)
    train_rows: list[dict] = field(default_factory=list)
    logged: dict[str, list[int]] = field(default_factory=dict)  # logger -> [eval rows, train rows] sent to it


class Trainer:
    def __init__(self, cfg: TrainConfig, out: Path, progress: bool = True, bar: bool = True,
                 label: str | None = None, tracking: Tracking | None = None) -> None:  # fmt: skip
        self.cfg, self.out, self.show_progress, self.bar = cfg, Path(out), progress, bar
        self.tracking, self.tracker = tracking or Tracking(), Tracker({}, {})
        self.label = label or self.out.name
        self.task = get_task(cfg.task)
        specs = cfg.specs
        self.needs = PriorSet.needs(specs)
        writable_dir(self.out, "run directory")  # a bad --out fails here, before any env, renderer or prior exists
        self.env = MetaWorldEnv(self.task, cfg.seed, render=self.renders or cfg.video_every > 0,
                                action_repeat=cfg.action_repeat,
                                image_size=cfg.image_size, layout=cfg.layout)  # fmt: skip
        try:
            self.priors = PriorSet.build(specs, self.task, cfg.seed)
        except BaseException:  # a bad checkpoint, Ctrl-C while loading: free the renderer now
            self.env.close()
            raise
        torch.manual_seed(cfg.seed)
        pixels = cfg.obs == "pixels"
        # the method's agent, known here only through the `Agent` protocol (priorzoo.agent.base)
        self.agent: Agent = make_agent(get_method(cfg.method).agent, cfg.agent, obs_shape(cfg), ACTION_DIM)
        self.replay = Replay(self.fields(), self.env.steps_per_episode, cfg.replay_capacity,
                             "frame" if pixels else "state", cfg.frame_stack, cfg.nstep,
                             cfg.discount, cfg.reward, cfg.seed)  # fmt: skip
        self.c = Counters()
        self._stop = 0  # SIGINTs received
        self._ckpt_frame = 0  # frame of the last checkpoint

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

    # ---- observations --------------------------------------------------------------------
    def agent_obs(self, frames: list[np.ndarray], s: Step) -> np.ndarray:
        if self.cfg.obs == "state":
            return s.state
        # the same frames the replay stacks for this step (the first repeated at the start)
        idx = stack_indices(np.array(len(frames) - 1), self.cfg.frame_stack)
        return np.concatenate([frames[i] for i in idx], axis=0)

    # ---- one episode -----------------------------------------------------------------------
    def run_episode(self, seed: int, train: bool,
                    video: bool = False) -> tuple[dict[str, np.ndarray], dict[str, float]]:  # fmt: skip
        if train:
            self.priors.begin_episode(self.env, seed)
        # the agent acts on the policy prior (an extension): ask it at every step, and store
        # exactly what it answered; otherwise it runs once, batched, on the finished episode
        per_step = train and self.agent.acts_on_prior and self.priors.policy is not None
        # frames are for the priors (training only), a pixel agent and a video: a state agent's
        # other evaluation episodes render nothing
        render = self.renders if train else (self.cfg.obs == "pixels" or video)
        s = self.env.reset(seed, render=render)
        rows: list[dict] = []
        frames: list[np.ndarray] = []
        metrics: dict[str, float] = {}
        acted = 0  # steps that acted with the policy prior's action
        while True:
            if s.frame is not None:
                frames.append(s.frame)
            row = {"state": s.state, "env_reward": s.reward, "success": s.success}
            if s.frame is not None:
                row["frame"] = s.frame
            if per_step:
                obs = {k: np.asarray(row[k])[None] for k in OBS_KEYS if k in row}
                row["prior_action"] = self.priors(obs, kinds=("policy",))["prior_action"][0]
            rows.append(row)
            if s.last:
                break
            action = self.agent.act(self.agent_obs(frames, s), self.c.step, eval_mode=not train,
                                    prior_action=row.get("prior_action"))  # fmt: skip
            row["action"] = action
            acted += self.agent.acted_on_prior
            if train:
                self.c.step += 1
                if self.c.step * self.cfg.action_repeat >= self.cfg.num_seed_frames and \
                        self.c.step % self.cfg.update_every_steps == 0:  # fmt: skip
                    metrics = self.agent.update(self.replay.sample(self.cfg.batch_size), self.c.step)
            s = self.env.step(action, render=render)
            if train:
                self.c.frame += self.frames_of(len(rows))
        metrics = {**metrics, "prior_acts": acted / max(1, len(rows) - 1)}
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
            episode.update(self.priors({k: episode[k] for k in OBS_KEYS if k in episode}, kinds=kinds))
        return episode, metrics

    def frames_of(self, steps_done: int) -> int:
        """Frames the last agent step took (the final one may repeat fewer times)."""
        return min(self.cfg.action_repeat, self.task.horizon - (steps_done - 1) * self.cfg.action_repeat)

    def evaluate(self) -> dict:
        successes, returns = [], []
        for i in range(self.cfg.eval_episodes):
            film = i == 0 and self.video_due()  # rendering consumes no RNG: results are the same either way
            ep, _ = self.run_episode(episode_seed(self.cfg.seed, 1, i), train=False, video=film)
            if film:
                write_mp4(self.out / "videos" / f"frame_{self.c.frame}.mp4", ep["frame"], ep["success"])
            successes.append(float(ep["success"].max()))
            returns.append(float(ep["env_reward"].sum()))
        self.c.evals += 1
        row = {"frame": self.c.frame, "step": self.c.step, "episode": self.c.episode,
               "success_rate": float(np.mean(successes)), "return": float(np.mean(returns)),
               "wall_time": round(self.c.wall_time, 2)}  # fmt: skip
        self.c.eval_rows.append(row)
        return row

    def video_due(self) -> bool:
        """The first episode of every `video_every`-th evaluation, and of the last, is filmed."""
        every = self.cfg.video_every
        return every > 0 and (self.c.evals % every == 0 or self.c.frame >= self.cfg.frames)

    # ---- the loop --------------------------------------------------------------------------
    def train(self) -> list[dict]:
        try:
            with DirLock(self.out, "training run"):
                self.check_config()
                if self.renders and self.cfg.obs == "state" and self.show_progress:  # after any usage error
                    readers = [str(s) for s in self.cfg.specs.values() if "frame" in needs_of(s)]
                    print(f"note: rendering {self.cfg.image_size}x{self.cfg.image_size} frames for "
                          f"{', '.join(readers)} (the agent itself sees the state)", file=sys.stderr)
                self.resume()
                with Tracker.open(self.tracking, self.out, self.cfg.to_dict(), self.c) as self.tracker:
                    return self._train()
        finally:  # free the GL context now: at interpreter exit its teardown prints EGL errors
            self.env.close()

    def _train(self) -> list[dict]:
        old = signal.signal(signal.SIGINT, self._on_sigint)
        progress = Progress(self.cfg.frames, self.c.frame, self.show_progress, self.bar, self.label)
        try:
            while True:
                if self.c.frame >= self.c.evals * self.cfg.eval_every_frames or self.c.frame >= self.cfg.frames:
                    if not self.c.eval_rows or self.c.eval_rows[-1]["frame"] != self.c.frame:
                        progress.eval(self.evaluate())
                    self.checkpoint()
                if self.c.frame >= self.cfg.frames or self._stop:
                    break
                start, frame0 = time.perf_counter(), self.c.frame
                ep, metrics = self.run_episode(episode_seed(self.cfg.seed, 0, self.c.episode), train=True)
                self.replay.save_episode(self.out / REPLAY, self.c.episode, ep)
                self.replay.add(ep)
                self.c.episode += 1
                elapsed = time.perf_counter() - start
                self.c.wall_time += elapsed
                self.c.train_rows.append(self.train_row(ep, metrics, (self.c.frame - frame0) / elapsed))
                progress.update(self.c.frame)
                if self.c.frame >= self._ckpt_frame + self.cfg.checkpoint_every_frames:
                    self.checkpoint()
        finally:
            signal.signal(signal.SIGINT, old)
            progress.close()
        if self._stop:
            self.checkpoint()
            raise KeyboardInterrupt
        return self.c.eval_rows

    def train_row(self, ep: dict, metrics: dict, fps: float) -> dict:
        reward = float(np.sum(transition_rewards(ep, self.replay.reward)))
        return {"frame": self.c.frame, "episode": self.c.episode, "success": float(ep["success"].max()),
                "return": float(ep["env_reward"].sum()), "reward": round(reward, 4),
                **{k: round(metrics.get(k, float("nan")), 5) for k in ("critic_loss", "q", "prior_gap", "prior_acts")},
                "fps": round(fps, 1)}  # fmt: skip

    def _on_sigint(self, signum, frame) -> None:
        self._stop += 1
        if self._stop > 1:
            raise KeyboardInterrupt
        print("\ninterrupt: finishing this episode, then checkpointing (Ctrl-C again to quit now)",
              file=sys.stderr)

    # ---- run directory, checkpoint, resume ----------------------------------------------
    def check_config(self) -> None:
        cfg_path = self.out / CONFIG
        if cfg_path.exists():
            old = TrainConfig.from_dict(json.loads(cfg_path.read_text()))
            diff = old.differences(self.cfg)
            if diff:
                raise UsageError(f"'{self.out}' holds a run with another config ({'; '.join(diff[:3])}); "
                                 "use a new --out or the same settings")
        atomic_write(cfg_path, self.cfg.dumps())

    def checkpoint(self) -> None:
        self.tracker.send(self.c.eval_rows, self.c.train_rows)  # before the checkpoint that records it as sent
        state = {
            "agent": self.agent.state_dict(),
            "priors": self.priors.state_dict(),
            "replay_rng": self.replay.rng.bit_generator.state,
            "replay_episodes": self.replay.num_episodes,
            "torch_rng": torch.get_rng_state(),
            "counters": self.c.__dict__,
        }
        if torch.cuda.is_available():
            state["cuda_rng"] = torch.cuda.get_rng_state_all()
        atomic_write(self.out / CHECKPOINT, lambda tmp: torch.save(state, tmp))
        self._ckpt_frame = self.c.frame
        write_csv(self.out / EVAL_CSV, EVAL_FIELDS, self.c.eval_rows)
        write_csv(self.out / TRAIN_CSV, TRAIN_FIELDS, self.c.train_rows)

    def resume(self) -> None:
        path = self.out / CHECKPOINT
        if not path.exists():
            return
        state = torch.load(path, weights_only=True, map_location="cpu")
        self.agent.load_state_dict(state["agent"])
        self.priors.load_state_dict(state["priors"])
        self.replay.load_episodes(self.out / REPLAY, state["replay_episodes"])
        self.replay.rng.bit_generator.state = state["replay_rng"]
        torch.set_rng_state(state["torch_rng"])
        if "cuda_rng" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        self.c = Counters(**state["counters"])
        self._ckpt_frame = self.c.frame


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
    return Trainer(cfg, out, progress, bar, label, tracking).train()
