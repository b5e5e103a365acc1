"""Gymnasium environment of the H1-hand suite (our re-creation of HumanoidBench's ``h1hand-*`` tasks)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from envs._renderers import release_at_exit
from envs.h1hand.robot import keyframe_qpos
from envs.h1hand.scenes import build_model
from envs.h1hand.tasks import TASKS

IMPLEMENTATION = "sb3_tdmpc_pc2"
ROBOT_NQ, ROBOT_NV = 76, 75


class H1HandEnv(gym.Env):
    """The H1-hand humanoid (61 position actuators) in one of the 14 HumanoidBench locomotion scenes.

    :param task: one of :data:`envs.h1hand.tasks.TASKS` (``"run"``, ``"stand"``, ...)
    :param render_mode: ``None`` or ``"rgb_array"`` (tracking camera following the pelvis)
    :param frame_skip: physics steps (0.002 s) per control step
    :param reset_noise_scale: half-width of the uniform noise added to every robot ``qpos`` entry on reset
    :param width: rendered image width
    :param height: rendered image height
    :param implementation: which implementation this is (ours; kept in the spec kwargs for clarity)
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
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"Unknown h1hand task {task!r}; choose one of {sorted(TASKS)}.")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"Unsupported render_mode {render_mode!r}.")
        if implementation != IMPLEMENTATION:
            raise ValueError(f"This class is the {IMPLEMENTATION!r} implementation, not {implementation!r}.")
        self.task_name, self.render_mode = task, render_mode
        self.frame_skip, self.reset_noise_scale = frame_skip, reset_noise_scale
        self.width, self.height = width, height
        self.model = build_model(task)
        self.data = mujoco.MjData(self.model)
        self.task = TASKS[task](self.model)
        self.init_qpos = self.model.qpos0.copy()
        self.init_qpos[:ROBOT_NQ] = keyframe_qpos()
        self.init_qpos[2] += self.task.robot_height
        low, high = self.model.actuator_ctrlrange.T
        self._ctrl_mid, self._ctrl_half = (high + low) / 2, (high - low) / 2
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.model.nu,), dtype=np.float32)
        obs_dim = self.model.nq + self.model.nv + self.task.observation(self.data).size
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        self._renderer: mujoco.Renderer | None = None

    @property
    def dt(self) -> float:
        """Duration of one control step (0.02 s)."""
        return self.model.opt.timestep * self.frame_skip

    def action_to_ctrl(self, action: np.ndarray) -> np.ndarray:
        """Map an action in ``[-1, 1]`` linearly onto each actuator's ctrlrange (0 is mid-range)."""
        return self._ctrl_mid + np.clip(action, -1.0, 1.0) * self._ctrl_half

    def ctrl_to_action(self, ctrl: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`action_to_ctrl` (for scripted controllers)."""
        return ((np.asarray(ctrl) - self._ctrl_mid) / self._ctrl_half).astype(np.float32)

    def keyframe_action(self) -> np.ndarray:
        """The action commanding every actuator to its joint's (or tendon's) keyframe value."""
        scratch = mujoco.MjData(self.model)
        scratch.qpos[:] = self.init_qpos
        mujoco.mj_forward(self.model, scratch)
        return self.ctrl_to_action(scratch.actuator_length)

    def _get_obs(self) -> np.ndarray:
        d = self.data
        return np.concatenate([d.qpos, d.qvel, self.task.observation(d)]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        noise = self.np_random.uniform(-self.reset_noise_scale, self.reset_noise_scale, ROBOT_NQ)
        self.data.qpos[:] = self.init_qpos
        self.data.qpos[:ROBOT_NQ] += noise
        self.task.reset(self.data, self.np_random)
        mujoco.mj_forward(self.model, self.data)
        return self._get_obs(), {"implementation": IMPLEMENTATION}

    def step(self, action: np.ndarray):
        self.data.ctrl[:] = self.action_to_ctrl(action)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        reward, info = self.task.reward(self.data)
        terminated = self.task.terminated(self.data)
        return self._get_obs(), reward, terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
            release_at_exit(self)
        self._renderer.update_scene(self.data, camera="track")
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
