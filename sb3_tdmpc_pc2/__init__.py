"""TD-M(PC)^2 and TD-MPC2 as Stable-Baselines3 algorithms. Importing this package registers the envs."""

from sb3_tdmpc_pc2._envs_import import import_envs as _import_envs
from sb3_tdmpc_pc2.algorithm import TDMPC2, TDMPCPC2
from sb3_tdmpc_pc2.buffer import PlannerReplayBuffer, TrajectorySamples
from sb3_tdmpc_pc2.callbacks import ValueBiasCallback
from sb3_tdmpc_pc2.planner import PlannerConfig
from sb3_tdmpc_pc2.policy import TDMPCPolicy
from sb3_tdmpc_pc2.presets import PRESETS, get_preset
from sb3_tdmpc_pc2.world_model import MODEL_SIZES, WorldModel

_import_envs()  # registers the Gymnasium IDs; refuses a foreign `envs` module that shadows ours

__version__ = "0.1.0"

__all__ = [
    "MODEL_SIZES",
    "PRESETS",
    "PlannerConfig",
    "PlannerReplayBuffer",
    "TDMPC2",
    "TDMPCPC2",
    "TDMPCPolicy",
    "TrajectorySamples",
    "ValueBiasCallback",
    "WorldModel",
    "get_preset",
]
