"""Meta-World episodes the way the paper runs them.

- action repeat (default 2), horizon in frames (FACTS: ROT counts it before action repeat), so an
  episode of 125 frames is 63 agent steps, the last one repeating once;
- observations: the 39-dim state and, when rendering, one 84x84 RGB frame per agent step, shown
  upright (MuJoCo's corner cameras render upside-down; we flip rows) with the fast offscreen
  settings (no shadows, reflections or multisampling: ~10x faster on CPU, FACTS.md);
- success is reported per agent step as "success at any sub-step"; an episode succeeds if any of
  its steps did (Meta-World's flag is not sticky);
- every episode is seeded on its own (`reset(episode_seed)`), so a resumed run or an evaluation
  replays exactly the same layouts; with `layout="random"` each episode seed draws its own object
  and goal positions, with `layout="fixed"` every episode uses the layout of the run seed.

Several rendering envs may live in one process (a group of runs has one each): each renders
through its own MuJoCo renderer, which makes its GL context current first, and their frames are
the same as alone (tests/test_group.py). What breaks is closing one while others still render
(FACTS.md), so the trainer keeps its envs for training and evaluation alike and closes them all
at the end.
"""

from __future__ import annotations

import atexit
import functools
import os
import weakref
from dataclasses import dataclass, field

import numpy as np

from priorzoo.errors import UsageError
from priorzoo.tasks import Task

os.environ.setdefault("MUJOCO_GL", "egl")

STATE_DIM = 39
ACTION_DIM = 4
LAYOUTS = ("random", "fixed")
# the Sawyer's bodies by name prefix: 17 in every task, links, hand, claws and finger pads
ARM_BODIES = ("right_l", "right_hand", "hand", "rightclaw", "leftclaw", "rightpad", "leftpad")

# Rendering envs still open when the interpreter exits are closed by an `atexit` handler while
# the GL bindings still work: left to the garbage collector at shutdown, MuJoCo's renderer and GL
# context finalisers find them torn down and print tracebacks after the program's last line.
# The handler is registered after MuJoCo's first GL context exists, because MuJoCo registers its
# own `eglTerminate` then and atexit runs handlers last-in, first-out.
_OPEN: weakref.WeakSet[MetaWorldEnv] = weakref.WeakSet()
_exit_handler_registered = False


def _close_open_envs() -> None:
    for env in list(_OPEN):
        env.close()


def _track(env: MetaWorldEnv) -> None:
    global _exit_handler_registered
    _OPEN.add(env)
    if not _exit_handler_registered:
        atexit.register(_close_open_envs)
        _exit_handler_registered = True


@dataclass
class Step:
    """What one agent step (or a reset) returns."""

    state: np.ndarray  # (39,) float32
    frame: np.ndarray | None  # (3, H, W) uint8 when rendering
    reward: float  # Meta-World's dense reward, summed over the repeated sub-steps
    success: float  # 1.0 if the task was solved at any sub-step of this step
    last: bool  # the horizon was reached
    info: dict = field(default_factory=dict)


class MetaWorldEnv:
    def __init__(
        self,
        task: Task,
        seed: int,
        render: bool = False,
        action_repeat: int = 2,
        image_size: int = 84,
        layout: str = "random",
        camera: str | None = None,
    ) -> None:
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

        if layout not in LAYOUTS:
            raise UsageError(f"unknown layout '{layout}'; accepted: {', '.join(LAYOUTS)}")
        self.task, self.seed, self.layout = task, seed, layout
        self.action_repeat, self.image_size = action_repeat, image_size
        self.camera = camera or task.camera
        env = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task.env_id}-goal-observable"](seed=seed)
        env.max_path_length = task.horizon
        # Draw layouts from the env's own seeded generator, never from the global numpy RNG.
        env.seeded_rand_vec = True
        env._freeze_rand_vec = layout == "fixed"
        self._env = env
        self._renderer = None
        if render:
            import mujoco

            _ = self.camera_id  # an unknown camera is refused before a renderer exists
            env.model.vis.quality.offsamples = 0
            env.model.light_castshadow[:] = 0
            env.model.mat_reflectance[:] = 0
            self._renderer = mujoco.Renderer(env.model, image_size, image_size)
            _track(self)

    @property
    def renders(self) -> bool:
        return self._renderer is not None

    @property
    def steps_per_episode(self) -> int:
        return -(-self.task.horizon // self.action_repeat)

    def render(self) -> np.ndarray:
        assert self._renderer is not None, "env was built with render=False"
        self._renderer.update_scene(self._env.data, camera=self.camera)
        img = self._renderer.render()[::-1]  # upright
        return np.ascontiguousarray(img.transpose(2, 0, 1))

    def reset(self, episode_seed: int, render: bool = True) -> Step:
        """`render=False` skips this frame on a rendering env (Step.frame is None)."""
        if self.layout == "random":
            self._env.seed(int(episode_seed))
        state, _ = self._env.reset()
        self._solved = False
        return Step(state.astype(np.float32), self._frame(render), 0.0, 0.0, False)

    def step(self, action: np.ndarray, render: bool = True) -> Step:
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        reward, success, last, info = 0.0, 0.0, False, {}
        for _ in range(self.action_repeat):
            state, r, _, truncated, info = self._env.step(action)
            reward += float(r)
            success = max(success, float(info["success"]))
            if truncated:
                last = True
                break
        return Step(state.astype(np.float32), self._frame(render), reward, success, last, info)

    def _frame(self, render: bool) -> np.ndarray | None:
        return self.render() if render and self._renderer is not None else None

    @functools.cached_property
    def camera_id(self) -> int:
        """MuJoCo's id of this env's camera; a camera the scene does not have is refused."""
        import mujoco

        model = self._env.model
        camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        if camera < 0:
            cams = [model.camera(i).name for i in range(model.ncam)]
            raise UsageError(f"unknown camera '{self.camera}'; accepted: {', '.join(cams)}")
        return camera

    @functools.cached_property
    def arm_bodies(self) -> list[str]:
        """The names of the arm's bodies (ARM_BODIES), in MuJoCo's body order: arm_keypoints' rows."""
        model = self._env.model
        return [model.body(i).name for i in range(model.nbody) if model.body(i).name.startswith(ARM_BODIES)]

    @functools.cached_property
    def _arm_ids(self) -> list[int]:
        return [self._env.model.body(name).id for name in self.arm_bodies]

    def arm_keypoints(self) -> np.ndarray:
        """(17, 2) float32: where each of the arm's bodies (`arm_bodies`, in that order) is now in this
        env's frame, as (column, row) in pixels of the upright image_size frame, sub-pixel: its
        origin through a pinhole at the camera's pose and vertical field of view, as MuJoCo
        renders. Needs no renderer. The labels a frame model can learn to read the arm's pose
        from (a single camera shows the hand's depth only through it: idm_ceiling.md)."""
        model, data, camera, bodies = self._env.model, self._env.data, self.camera_id, self._arm_ids
        focal = self.image_size / (2 * np.tan(np.radians(model.cam_fovy[camera]) / 2))
        relative = (data.xpos[bodies] - data.cam_xpos[camera]) @ data.cam_xmat[camera].reshape(3, 3)
        # the camera looks down its -z; render() flips MuJoCo's rows, so the rows run along its +y
        return ((self.image_size - 1) / 2 + focal * relative[:, :2] / -relative[:, 2:]).astype(np.float32)

    @property
    def unwrapped(self):
        """The Meta-World env itself (scripted policies and goal capture read it)."""
        return self._env

    def close(self) -> None:
        """Free the renderer and its GL context now (safe to call twice)."""
        _OPEN.discard(self)
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._env.close()
