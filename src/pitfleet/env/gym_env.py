"""Gymnasium registration ``pitfleet/MineDispatch-v0`` for external multi-agent code (EPyMARL's gymma).

Actions are a Tuple of Discrete, observations a Tuple of Box, ``n_agents`` an attribute. Such code ignores
masks, so a masked-out action acts as NOOP and is counted (``info["invalid_actions"]``); the masks are in
``info["action_mask"]`` for code that wants them. The reward is the team reward (a float).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from pitfleet.env.config import EnvConfig
from pitfleet.env.core import MineDispatchEnv
from pitfleet.env.make import build_config, build_mine
from pitfleet.mine.model import Mine

ENV_ID = "pitfleet/MineDispatch-v0"


class MineDispatchGymEnv(gymnasium.Env):
    """A shift as one Gymnasium env with a tuple of agents."""

    metadata = {"render_modes": []}  # noqa: RUF012 - Gymnasium declares it as an instance attribute

    def __init__(self, mine: str | Mine = "moderate", test_set: int | None = None, trucks: int | None = None,
                 config: EnvConfig | None = None, **settings: Any) -> None:
        self.core = MineDispatchEnv(build_mine(mine, test_set, trucks), build_config(config, settings))
        self.n_agents = self.core.n_agents
        box = spaces.Box(-1.0, 1.0, (self.core.obs_size,), dtype=np.float32)
        self.observation_space = spaces.Tuple([box] * self.n_agents)
        self.action_space = spaces.Tuple([spaces.Discrete(self.core.n_actions)] * self.n_agents)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[tuple, dict]:
        """Start a shift; unknown ``options`` keys are ignored."""
        super().reset(seed=seed)
        if seed is None and self.np_random is not None:
            seed = int(self.np_random.integers(2**31))
        self.core.reset(seed)
        return tuple(self.core.get_obs_array()), self._info()

    def step(self, actions: Any) -> tuple[tuple, float, bool, bool, dict]:
        """One action per truck."""
        reward, terminated, truncated, info = self.core.step(np.asarray(actions, dtype=np.int64))
        out = self._info()
        out["invalid_actions"] = info["invalid_actions"]
        if "kpis" in info:
            out["kpis"] = info["kpis"].to_dict()
        return tuple(self.core.get_obs_array()), reward, terminated, truncated, out

    def _info(self) -> dict[str, Any]:
        return {"action_mask": self.core.get_avail_actions(), "state": self.core.get_state()}


def register() -> None:
    """Register ``pitfleet/MineDispatch-v0`` with Gymnasium (done on ``import pitfleet.env``)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="pitfleet.env.gym_env:MineDispatchGymEnv")
