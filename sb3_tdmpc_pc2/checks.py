"""What :class:`~sb3_tdmpc_pc2.algorithm.TDMPCPC2` refuses before it trains, each with the problem and the fix
named: hyperparameters out of range, spaces it cannot learn on, a batch the replay buffer can never hold, an
env whose episode length (for the discount and the seed phase) cannot be found, an env whose spaces differ
from a model's.
"""

from __future__ import annotations

from numbers import Integral, Real
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

#: What the checks read the hyperparameters from: a :class:`~sb3_tdmpc_pc2.algorithm.TDMPCPC2` (or anything with
#: its attributes). Not imported, not even for type checking: ``algorithm`` imports this module, and the
#: dependencies run one way.
Hyperparameters = Any

#: The hyperparameters that are integers (``None`` allowed for the second group): ``bool`` is not one here.
INTEGER_HYPERPARAMETERS = tuple(
    "buffer_size batch_size gradient_steps horizon num_samples num_elites num_pi_trajs num_bins model_size".split()
)
OPTIONAL_INTEGER_HYPERPARAMETERS = ("learning_starts", "iterations", "pretrain_steps")
#: The hyperparameters that are real numbers (an int will do; a bool will not), ``None`` allowed for the second group.
FLOAT_HYPERPARAMETERS = tuple(
    "tau temperature min_std max_std prior_coef scale_threshold entropy_coef awac_lambda nominal_policy_prob rho "
    "consistency_coef reward_coef value_coef enc_lr_scale grad_clip_norm vmin vmax".split()
)
OPTIONAL_FLOAT_HYPERPARAMETERS = ("discount",)


def _type_error(model: Hyperparameters) -> str | None:
    """What is wrong with the first hyperparameter of the wrong type (``"num_samples must be an int, got '64' (a
    str)"``), or ``None``."""

    def is_int(value: Any) -> bool:
        return isinstance(value, Integral) and not isinstance(value, (bool, np.bool_))

    def is_float(value: Any) -> bool:
        return isinstance(value, Real) and not isinstance(value, (bool, np.bool_))

    kinds = [
        *((name, "an int", is_int) for name in INTEGER_HYPERPARAMETERS),
        *((name, "an int or None", lambda v: v is None or is_int(v)) for name in OPTIONAL_INTEGER_HYPERPARAMETERS),
        *((name, "a float", is_float) for name in FLOAT_HYPERPARAMETERS),
        *((name, "a float or None", lambda v: v is None or is_float(v)) for name in OPTIONAL_FLOAT_HYPERPARAMETERS),
        ("learning_rate", "a float or a schedule", lambda v: is_float(v) or callable(v)),
        ("episodic", "a bool", lambda v: isinstance(v, (bool, np.bool_))),
        ("num_threads", "'auto', None or an int", lambda v: v is None or v == "auto" or is_int(v)),
    ]
    for name, expected, fits in kinds:
        value = getattr(model, name)
        if not fits(value):
            return f"{name} must be {expected}, got {value!r} (a {type(value).__name__})"
    return None


def check_hyperparameters(model: Hyperparameters) -> None:
    """Refuse hyperparameters of the wrong type or out of their range, naming the value and the type or range.

    :raises TypeError: for the first one of the wrong type (checked before the ranges)
    :raises ValueError: for the first one out of range
    """
    if (wrong := _type_error(model)) is not None:
        raise TypeError(f"Invalid hyperparameter: {wrong}.")
    checks = [
        (model.learning_starts >= 0, f"learning_starts must be >= 0, got {model.learning_starts}"),  # None: 0 here
        (model.horizon >= 1, f"horizon must be >= 1, got {model.horizon}"),
        (model.num_samples >= 1, f"num_samples must be >= 1, got {model.num_samples}"),
        (
            1 <= model.num_elites <= model.num_samples,
            f"num_elites ({model.num_elites}) must be in [1, num_samples ({model.num_samples})]",
        ),
        (
            0 <= model.num_pi_trajs < model.num_samples,
            f"num_pi_trajs ({model.num_pi_trajs}) must be in [0, num_samples ({model.num_samples}))",
        ),
        (model.iterations is None or model.iterations >= 1, f"iterations must be >= 1, got {model.iterations}"),
        (0 < model.min_std <= model.max_std, f"need 0 < min_std <= max_std, got {model.min_std}, {model.max_std}"),
        (model.temperature > 0, f"temperature must be > 0, got {model.temperature}"),
        (model.prior_coef >= 0, f"prior_coef must be >= 0, got {model.prior_coef}"),
        (model.entropy_coef >= 0, f"entropy_coef must be >= 0, got {model.entropy_coef}"),
        (model.awac_lambda > 0, f"awac_lambda must be > 0, got {model.awac_lambda}"),
        (
            0 <= model.nominal_policy_prob <= 1,
            f"nominal_policy_prob must be in [0, 1], got {model.nominal_policy_prob}",
        ),
        (0 < model.rho <= 1, f"rho must be in (0, 1], got {model.rho}"),
        (0 < model.tau <= 1, f"tau must be in (0, 1], got {model.tau}"),
        (model.batch_size >= 1, f"batch_size must be >= 1, got {model.batch_size}"),
        (model.grad_clip_norm > 0, f"grad_clip_norm must be > 0, got {model.grad_clip_norm}"),
        (model.num_bins >= 2, f"num_bins must be >= 2, got {model.num_bins}"),
        (model.vmin < model.vmax, f"need vmin < vmax, got {model.vmin}, {model.vmax}"),
        (model.buffer_size > model.horizon, f"buffer_size must exceed horizon, got {model.buffer_size}"),
        (model.discount is None or 0 <= model.discount <= 1, f"discount must be in [0, 1], got {model.discount}"),
        (model.pretrain_steps is None or model.pretrain_steps >= 0, "pretrain_steps must be >= 0"),
        (
            model.num_threads in ("auto", None) or model.num_threads >= 1,
            f"num_threads must be 'auto', None or >= 1, got {model.num_threads!r}",
        ),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(f"Invalid hyperparameter: {message}.")


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """Refuse spaces TDMPCPC2 cannot learn on (a non-Box or unbounded action space, Dict or image
    observations), naming the fix.

    :raises TypeError: for a space of the wrong kind
    :raises ValueError: for an unbounded action space
    """
    if not isinstance(action_space, spaces.Box):
        raise TypeError(
            f"TDMPCPC2 needs a continuous (Box) action space, got {action_space}. For discrete actions use "
            "an algorithm such as DQN or PPO."
        )
    if not np.all(np.isfinite(action_space.low)) or not np.all(np.isfinite(action_space.high)):
        raise ValueError(
            f"TDMPCPC2 needs a bounded action space, got {action_space}: its actions are planned and squashed "
            "within the bounds. Give the env's action space the finite bounds its actions really take (e.g. "
            "Box(-2.0, 2.0, shape)), and, if you like, rescale it to [-1, 1] with "
            "gymnasium.wrappers.RescaleAction(env, -1.0, 1.0)."
        )
    if isinstance(observation_space, spaces.Dict):
        raise TypeError(
            "TDMPCPC2 takes flat vector observations, got a Dict observation space. Wrap the env in "
            "gymnasium.wrappers.FlattenObservation."
        )
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise TypeError(
            f"TDMPCPC2 takes flat vector observations, got {observation_space} (images are not supported). "
            "Use state observations, or wrap the env in gymnasium.wrappers.FlattenObservation."
        )


def check_batch_fits(batch_size: int, n_envs: int, horizon: int, capacity: int, buffer_size: int) -> None:
    """Refuse a ``batch_size`` that the replay buffer can never hold, for the current ``n_envs``.

    A batch of windows needs ``horizon + ceil(batch_size / n_envs)`` steps in each env's stream (see
    ``TDMPCPC2._replay_buffer_ready``); each stream keeps ``capacity`` (``buffer_size // n_envs``) steps.
    When that is fewer, updates would wait forever and nothing would be learned.

    :raises ValueError: naming both numbers and the ``buffer_size`` (or ``batch_size``) that would fit
    """
    needed = horizon + -(-batch_size // n_envs)
    if capacity >= needed:
        return
    per_env = f" per env (n_envs={n_envs})" if n_envs > 1 else ""
    fixes = [f"buffer_size >= {n_envs * needed}"]
    if capacity > horizon:
        fixes.append(f"batch_size <= {n_envs * (capacity - horizon)}")
    if n_envs > 1:
        fixes.append("fewer envs")
    raise ValueError(
        f"The replay buffer can never hold a batch: batch_size={batch_size} needs {needed} steps{per_env} "
        f"(horizon {horizon} + batch_size / n_envs), but buffer_size={buffer_size} keeps {capacity}{per_env}, "
        f"so no update would ever run. Use {' or '.join(fixes)}."
    )


def find_episode_length(env: VecEnv, need: bool) -> int | None:
    """The time limit of the env: its spec, a TimeLimit wrapper, or the env's own ``episode_length``."""
    for attr in ("spec", "_max_episode_steps", "episode_length"):
        # has_attr first: a missing attribute kills a SubprocVecEnv worker instead of raising here.
        if not env.has_attr(attr):
            continue
        value = env.get_attr(attr, indices=0)[0]
        value = getattr(value, "max_episode_steps", value)
        if isinstance(value, (int, np.integer)) and value > 0:
            return int(value)
    if need:
        raise ValueError(
            "Could not infer the episode length (no time limit in the env's spec) to set the discount. "
            "Pass `discount=` explicitly (e.g. 0.99), or register the env with `max_episode_steps`."
        )
    return None


def env_name(env: Any) -> str:
    """The env's ID if it has one (``'Pendulum-v1'``), else its class name, for error messages."""
    spec = None
    if isinstance(env, VecEnv):
        spec = env.get_attr("spec", indices=0)[0] if env.has_attr("spec") else None
    elif isinstance(env, gym.Env):
        spec = env.spec
    return repr(spec.id) if spec is not None else type(getattr(env, "unwrapped", env)).__name__


def space_mismatch(source: str, observation_space: spaces.Space, action_space: spaces.Space, env: Any) -> ValueError:
    """The error for an env whose spaces differ from the model's."""
    return ValueError(
        f"The env {env_name(env)} does not fit {source}: the model has observation space {observation_space} and "
        f"action space {action_space}, the env has {env.observation_space} and {env.action_space}. Use an env with "
        "the model's spaces (the ID it was trained on, with the same wrappers), or load without `env=` to only predict."
    )
