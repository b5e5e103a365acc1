"""Gymnasium environment of the H1-hand suite (our re-creation of HumanoidBench's ``h1hand-*`` tasks)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs._gl import check_mujoco_gl, configure_headless_gl

configure_headless_gl()

import mujoco  # noqa: E402  (MUJOCO_GL must be set before mujoco is imported)

from envs._renderers import release_at_exit  # noqa: E402
from envs.h1hand.collision import COLLISION_MODELS  # noqa: E402
from envs.h1hand.scenes import build_model, keyframe_qpos  # noqa: E402
from envs.h1hand.tasks import TASKS  # noqa: E402

IMPLEMENTATION = "sb3_tdmpc_pc2"


class H1HandEnv(gym.Env):
    """The H1-hand humanoid (61 position actuators) in one of the 14 HumanoidBench locomotion scenes.

    Protocol as upstream: the action in ``[-1, 1]^61`` is mapped linearly onto each actuator's ctrlrange (as
    float32 bounds), then 10 physics steps of 2 ms; the observation is ``qpos ⊕ qvel`` of the whole scene (reach
    appends the left hand's position and the goal), as float32. Reset: the task's keyframe plus uniform noise of
    ``±reset_noise_scale`` on every ``qpos`` entry (free objects and quaternions included), zero velocities, then
    the task's own reset; every draw comes from the env's seeded generator (``reset(seed=...)``).

    :param task: one of :data:`envs.h1hand.tasks.TASKS` (``"run"``, ``"stand"``, ...)
    :param render_mode: ``None`` or ``"rgb_array"`` (tracking camera following the robot)
    :param frame_skip: physics steps (0.002 s) per control step
    :param reset_noise_scale: half-width of the uniform noise added to every ``qpos`` entry on reset
    :param width: rendered image width
    :param height: rendered image height
    :param implementation: which implementation this is (ours; kept in the spec kwargs for clarity)
    :param collision: the robot's collision model: ``"hull"`` (upstream's 28 convex mesh hulls, the default) or
        ``"primitive"`` (primitives fitted to them; see :mod:`envs.h1hand.collision`)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50, "implementation": IMPLEMENTATION}

    def __init__(
        self,
        task: str = "run",
        render_mode: str | None = None,
        frame_skip: int = 10,
        reset_noise_scale: float = 0.01,
        width: int = 480,
        height: int = 480,
        implementation: str = IMPLEMENTATION,
        collision: str = "hull",
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"Unknown h1hand task {task!r}; choose one of {sorted(TASKS)}.")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"Unsupported render_mode {render_mode!r}.")
        if implementation != IMPLEMENTATION:
            raise ValueError(f"This class is the {IMPLEMENTATION!r} implementation, not {implementation!r}.")
        if not isinstance(frame_skip, (int, np.integer)) or frame_skip < 1:
            raise ValueError(f"frame_skip must be a positive integer, got {frame_skip!r}.")
        if collision not in COLLISION_MODELS:
            raise ValueError(f"Unknown collision model {collision!r}; choose one of {COLLISION_MODELS}.")
        if not reset_noise_scale >= 0:
            raise ValueError(f"reset_noise_scale must be non-negative, got {reset_noise_scale!r}.")
        self.task_name, self.render_mode = task, render_mode
        self.frame_skip, self.reset_noise_scale = int(frame_skip), float(reset_noise_scale)
        self.width, self.height = width, height
        self.collision = collision
        self.model = build_model(task, collision)
        self.data = mujoco.MjData(self.model)
        self.task = TASKS[task](self.model)
        self.init_qpos = keyframe_qpos(task)
        if self.init_qpos.shape != (self.model.nq,):
            raise ValueError(f"Keyframe of {task!r} has {self.init_qpos.size} entries, the model {self.model.nq}.")
        ctrlrange = self.model.actuator_ctrlrange.astype(np.float32)
        self._ctrl_low, self._ctrl_span = ctrlrange[:, 0], ctrlrange[:, 1] - ctrlrange[:, 0]
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.model.nu,), dtype=np.float32)
        obs_dim = self.model.nq + self.model.nv + self.task.observation(self.data).size
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        self._renderer: mujoco.Renderer | None = None

    @property
    def dt(self) -> float:
        """Duration of one control step (0.02 s)."""
        return self.model.opt.timestep * self.frame_skip

    @property
    def success_bar(self) -> float:
        """The episode return that counts as solving the task (HumanoidBench's bar)."""
        return self.task.success_bar

    def action_to_ctrl(self, action: np.ndarray) -> np.ndarray:
        """Map an action in ``[-1, 1]`` linearly onto each actuator's ctrlrange (0 is mid-range), as upstream
        does: ``(a + 1) / 2 · (high − low) + low`` with float32 bounds; actions outside are clipped."""
        return (np.clip(action, -1.0, 1.0) + 1) / 2 * self._ctrl_span + self._ctrl_low

    def ctrl_to_action(self, ctrl: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`action_to_ctrl` (for scripted controllers)."""
        return (2 * (np.asarray(ctrl) - self._ctrl_low) / self._ctrl_span - 1).astype(np.float32)

    def keyframe_action(self) -> np.ndarray:
        """The action commanding every actuator to its joint's (or tendon's) keyframe value."""
        scratch = mujoco.MjData(self.model)
        scratch.qpos[:] = self.init_qpos
        mujoco.mj_forward(self.model, scratch)
        return self.ctrl_to_action(scratch.actuator_length)

    def _get_obs(self) -> np.ndarray:
        d = self.data
        return np.concatenate([d.qpos, d.qvel, self.task.observation(d)]).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        noise = self.np_random.uniform(-self.reset_noise_scale, self.reset_noise_scale, self.model.nq)
        self.data.qpos[:] = self.init_qpos + noise
        mujoco.mj_forward(self.model, self.data)
        self.task.reset(self.data, self.np_random)
        mujoco.mj_forward(self.model, self.data)
        return self._get_obs(), {"implementation": IMPLEMENTATION}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.data.ctrl[:] = self.action_to_ctrl(action)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        reward, info = self.task.reward(self.data)
        terminated = self.task.terminated(self.data)
        info["per_timestep_reward"] = reward
        return self._get_obs(), reward, terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            check_mujoco_gl()
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
            release_at_exit(self)
        self._renderer.update_scene(self.data, camera="track")
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
