"""The multi-agent interface over the simulator: per-truck observations, global state, masks, team reward.

``MineDispatchEnv`` is the PyMARL-style core (its shape is one ``EnvSpec``, ``env.spec``);
``parallel_env`` wraps it as a PettingZoo ``ParallelEnv``;
``pitfleet/MineDispatch-v0`` is a Gymnasium registration for external MARL code; ``pymarl.PyMARLEnv`` is a
PyMARL ``MultiAgentEnv`` (see docs/guide/env.md).
Nothing here imports torch.
"""

from pitfleet.env.adapter import DispatcherPolicy
from pitfleet.env.config import AUTO, ENV_PRESETS, EnvConfig
from pitfleet.env.core import GRID_ACTIONS, NOOP, MineDispatchEnv, step_bound
from pitfleet.env.gym_env import ENV_ID, MineDispatchGymEnv, register
from pitfleet.env.observe import Observer, target_sites
from pitfleet.env.parallel import MineParallelEnv, parallel_env
from pitfleet.env.pymarl import PyMARLEnv
from pitfleet.env.spec import EnvSpec

register()

__all__ = [
    "AUTO", "ENV_ID", "ENV_PRESETS", "GRID_ACTIONS", "NOOP", "DispatcherPolicy", "EnvConfig", "EnvSpec",
    "MineDispatchEnv",
    "MineDispatchGymEnv", "MineParallelEnv", "Observer", "PyMARLEnv", "parallel_env", "register", "step_bound",
    "target_sites",
]
