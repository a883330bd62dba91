"""Gymnasium registration ``pitfleet/MineDispatch-v0`` for external multi-agent code (EPyMARL's gymma).

Actions are a Tuple of Discrete, observations a Tuple of Box, ``n_agents`` an attribute. Such code ignores
masks, so a masked-out action acts as NOOP and is counted (``info["invalid_actions"]``); the masks and the
global state are ``get_avail_actions()`` and ``get_state()`` for code that wants them, the KPIs ``kpis()``.
``info`` holds numbers only (runners add its values up). The reward is the team reward (a float).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from pitfleet.env.config import EnvConfig
from pitfleet.env.core import MineDispatchEnv
from pitfleet.env.make import build_config, build_mines
from pitfleet.mine.model import Mine
from pitfleet.sim.kpis import ShiftResult

ENV_ID = "pitfleet/MineDispatch-v0"


class MineDispatchGymEnv(gymnasium.Env):
    """A shift as one Gymnasium env with a tuple of agents.

    Args:
        mine: a preset name, a mine file path or a Mine.
        test_set: the preset's test set (default 1).
        trucks: rescale the fleet to this many trucks.
        config: env settings; or ``preset="learner"`` (see ``EnvConfig.preset``) and any EnvConfig field as a
            keyword.
        test_sets: several test sets of the preset instead of ``test_set``: each episode plays one, drawn
            from the env's generator.
    """

    metadata = {"render_modes": []}  # noqa: RUF012 - Gymnasium declares it as an instance attribute

    def __init__(self, mine: str | Mine = "moderate", test_set: int | None = None, trucks: int | None = None,
                 config: EnvConfig | None = None, test_sets: list[int] | None = None, **settings: Any) -> None:
        self.core = MineDispatchEnv(build_mines(mine, test_set, trucks, test_sets), build_config(config, settings))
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
        return tuple(self.core.get_obs_array()), {}

    def step(self, actions: Any) -> tuple[tuple, float, bool, bool, dict]:
        """One action per truck; ``info`` is the core env's (numbers only: ``invalid_actions``, ``tons``,
        ``dt_s``, ``episode_limit``)."""
        reward, terminated, truncated, info = self.core.step(np.asarray(actions, dtype=np.int64))
        return tuple(self.core.get_obs_array()), reward, terminated, truncated, info

    def get_avail_actions(self) -> np.ndarray:
        """(n_agents, n_actions) int8 masks of the current step."""
        return self.core.get_avail_actions()

    def get_state(self) -> np.ndarray:
        """The global state (float32) of the current step."""
        return self.core.get_state()

    def kpis(self) -> ShiftResult:
        """The shift's KPIs so far (the full shift once it has ended)."""
        return self.core.kpis()


def register() -> None:
    """Register ``pitfleet/MineDispatch-v0`` with Gymnasium (done on ``import pitfleet.env``)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="pitfleet.env.gym_env:MineDispatchGymEnv")
