"""The multi-agent interface over the simulator: per-truck observations, global state, masks, team reward.

``MineDispatchEnv`` is the PyMARL-style core; ``parallel_env`` wraps it as a PettingZoo ``ParallelEnv``;
``pitfleet/MineDispatch-v0`` is a Gymnasium registration for external MARL code (see docs/env.md).
Nothing here imports torch.
"""

from pitfleet.env.adapter import DispatcherPolicy
from pitfleet.env.config import EnvConfig
from pitfleet.env.core import GRID_ACTIONS, NOOP, MineDispatchEnv
from pitfleet.env.gym_env import ENV_ID, MineDispatchGymEnv, register
from pitfleet.env.observe import Observer, target_sites
from pitfleet.env.parallel import MineParallelEnv, parallel_env

register()

__all__ = [
    "ENV_ID", "GRID_ACTIONS", "NOOP", "DispatcherPolicy", "EnvConfig", "MineDispatchEnv", "MineDispatchGymEnv",
    "MineParallelEnv", "Observer", "parallel_env", "register", "target_sites",
]
