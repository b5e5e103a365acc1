"""A DeepMind Control task as a Gymnasium environment under the TD-MPC2 evaluation protocol."""

from __future__ import annotations

import logging
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs._gl import configure_headless_gl
from envs._renderers import release_at_exit
from envs.dmc.tasks import resolve

configure_headless_gl()

from dm_control import suite  # noqa: E402  (MUJOCO_GL must be set before dm_control is imported)
from shimmy.dm_control_compatibility import DmControlCompatibilityV0  # noqa: E402


def _drop_asset_deprecation(record: logging.LogRecord) -> bool:
    """Drop MuJoCo's notice about ``settotalmass`` in dm-control's own cheetah model, logged per load."""
    return "compiler attribute 'settotalmass' is deprecated" not in record.getMessage()


logging.getLogger("absl").addFilter(_drop_asset_deprecation)

#: Camera TD-MPC2 renders each domain with (0 unless listed).
_RENDER_CAMERA = {"quadruped": 2}


class DMCEnv(gym.Env[np.ndarray, np.ndarray]):
    """A ``dm_control.suite`` task under TD-MPC2's protocol, wrapping shimmy's ``DmControlCompatibilityV0``.

    * Observation: the dm-control observation dict flattened into one ``float32`` vector, keys in the
      order of the task's ``observation_spec()`` (see :attr:`observation_keys`), each value raveled.
    * Action: ``Box(-1, 1)``, ``float32``, mapped affinely onto the task's actuator bounds (as
      dm-control's ``action_scale`` wrapper does; the identity for tasks whose bounds are ``[-1, 1]``).
    * Each :meth:`step` applies the action ``action_repeat`` times and returns the summed reward.
    * An episode is ``episode_length`` agent steps and ends by truncation. dm-control's own time
      limit is disabled, so only a genuine terminal state of the task (which none of the
      locomotion/manipulation tasks has; ``lqr`` does) ends an episode by termination.
    * ``reset(seed=s)`` reseeds the task's random state (``task.random``), which draws the initial state.

    Resetting, seeding, rendering and closing go through shimmy's compatibility layer. :meth:`step`
    steps the dm-control environment that shimmy wraps directly and flattens its observation: the
    intermediate timesteps of an action repeat only contribute their reward, and skipping shimmy's
    per-step copy of the observation dict keeps the overhead over raw dm-control small
    (``python -m tools.benchmark_dmc``).

    :param task: A DMControl ID such as ``"cartpole-swingup"`` (see :func:`envs.dmc.env_ids`).
    :param action_repeat: dm-control steps per agent step.
    :param episode_length: Agent steps per episode.
    :param render_mode: ``None`` or ``"rgb_array"`` (rendered by dm-control's physics; set
        ``MUJOCO_GL=egl`` or ``osmesa`` on a machine without a display).
    :param render_height: Height of rendered frames in pixels.
    :param render_width: Width of rendered frames in pixels.
    :param camera_id: Camera to render from; ``None`` picks TD-MPC2's (2 for quadruped, else 0).
    :raises ValueError: For an unknown task (the message lists close matches) or a bad argument.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 25}
    observation_space: spaces.Box
    action_space: spaces.Box

    def __init__(
        self,
        task: str,
        action_repeat: int = 2,
        episode_length: int = 500,
        render_mode: str | None = None,
        render_height: int = 384,
        render_width: int = 384,
        camera_id: int | None = None,
    ) -> None:
        domain, task_name = resolve(task)
        if action_repeat < 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat}.")
        if episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}.")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = self.metadata["render_modes"]
            raise ValueError(f"render_mode must be None or one of {modes}, got {render_mode!r}.")

        self.task_id = task
        self.action_repeat = action_repeat
        self.episode_length = episode_length
        self.render_mode = render_mode

        self._dm_env = suite.load(domain, task_name, task_kwargs={"time_limit": float("inf")})
        render_kwargs = {
            "height": render_height,
            "width": render_width,
            "camera_id": _RENDER_CAMERA.get(domain, 0) if camera_id is None else camera_id,
        }
        self._env = DmControlCompatibilityV0(self._dm_env, render_mode=render_mode, render_kwargs=render_kwargs)

        obs_spec = self._dm_env.observation_spec()
        #: Keys of the dm-control observation dict, in the order they are concatenated.
        self.observation_keys: tuple[str, ...] = tuple(obs_spec)
        self._vector_observations = all(len(spec.shape) == 1 for spec in obs_spec.values())
        obs_dim = sum(int(np.prod(spec.shape)) for spec in obs_spec.values())
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)

        action_spec = self._dm_env.action_spec()
        self.action_space = spaces.Box(-1.0, 1.0, shape=action_spec.shape, dtype=np.float32)
        low = np.broadcast_to(action_spec.minimum, action_spec.shape).astype(np.float64)
        high = np.broadcast_to(action_spec.maximum, action_spec.shape).astype(np.float64)
        identity = bool(np.all(low == -1.0) and np.all(high == 1.0))
        # [-1, 1] -> [low, high]: action * scale + offset
        self._action_scale = None if identity else (high - low) / 2.0
        self._action_offset = None if identity else (high + low) / 2.0

        agent_dt = self._dm_env.control_timestep() * action_repeat
        self.metadata = {**self.metadata, "render_fps": round(1.0 / agent_dt)}
        self._elapsed_steps = 0
        self._closed = False
        self._releases_renderer = False

    @property
    def dm_env(self) -> Any:
        """The underlying dm-control environment (it takes actions in the task's own bounds)."""
        return self._dm_env

    @property
    def physics(self) -> Any:
        """The task's dm-control ``Physics``."""
        return self._dm_env.physics

    def _flatten(self, obs: dict[str, Any]) -> np.ndarray:
        if self._vector_observations:  # skip np.ravel, a measurable cost on cheap tasks
            parts = [obs[key] for key in self.observation_keys]
        else:
            parts = [np.ravel(obs[key]) for key in self.observation_keys]
        return np.concatenate(parts, dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``seed`` reseeds the task's random state (and :attr:`np_random`)."""
        super().reset(seed=seed)
        obs, _ = self._env.reset(seed=seed)
        self._elapsed_steps = 0
        return self._flatten(obs), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply ``action`` for ``action_repeat`` dm-control steps; return the summed reward."""
        if self._action_scale is not None and self._action_offset is not None:  # both set, or neither
            action = action * self._action_scale + self._action_offset
        dm_env = self._dm_env
        total_reward = 0.0
        for _ in range(self.action_repeat):
            timestep = dm_env.step(action)
            total_reward += timestep.reward or 0.0
            if timestep.last():
                break
        self._elapsed_steps += 1
        # dm_env semantics: a last timestep with discount 0 is terminal, any other last one a truncation
        terminated = timestep.last() and timestep.discount == 0.0
        truncated = not terminated and (timestep.last() or self._elapsed_steps >= self.episode_length)
        return self._flatten(timestep.observation), total_reward, terminated, truncated, {}

    def render(self) -> np.ndarray | None:
        """An ``(H, W, 3)`` ``uint8`` frame from dm-control's physics when ``render_mode="rgb_array"``."""
        frame = self._env.render()
        if frame is not None and not self._releases_renderer:
            self._releases_renderer = True  # after the first frame: dm-control's context now exists
            release_at_exit(self)
        return frame

    def close(self) -> None:
        """Free the dm-control physics (safe to call more than once)."""
        if not self._closed:
            self._closed = True
            self._env.close()
