"""PettingZoo ``ParallelEnv`` over ``MineDispatchEnv``: agents ``truck_0`` ... with masks in the observation."""

from __future__ import annotations

import functools
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from pitfleet.env.config import EnvConfig
from pitfleet.env.core import MineDispatchEnv
from pitfleet.env.make import build_config, build_mines
from pitfleet.mine.model import Mine
from pitfleet.sim.kpis import ShiftResult


class MineParallelEnv(ParallelEnv):
    """A shift as a PettingZoo parallel env.

    ``obs[agent] = {"observation": float32[obs_size], "action_mask": int8[n_actions]}``; every agent gets the
    team reward; ``infos[agent]`` has ``invalid_action``, ``deciding`` and ``dt_s`` (simulated seconds the
    step covered); ``state()`` is the global state, ``kpis()`` the shift's KPIs. The shift's end terminates
    every agent; the step cap (``episode_limit``) truncates them. ``reset()`` without a seed plays the env
    generator's next shift; ``test_sets=[...]`` draws one of several test sets per episode.
    """

    metadata: ClassVar[dict] = {"name": "pitfleet_mine_dispatch_v0", "render_modes": []}

    def __init__(self, mine: str | Mine = "moderate", test_set: int | None = None, trucks: int | None = None,
                 config: EnvConfig | None = None, test_sets: list[int] | None = None, **settings: Any) -> None:
        self.core = MineDispatchEnv(build_mines(mine, test_set, trucks, test_sets), build_config(config, settings))
        self.possible_agents = [f"truck_{i}" for i in range(self.core.n_agents)]
        self.agents: list[str] = []
        self.render_mode = None
        self._obs_space = spaces.Dict({
            "observation": spaces.Box(-1.0, 1.0, (self.core.obs_size,), dtype=np.float32),
            "action_mask": spaces.Box(0, 1, (self.core.n_actions,), dtype=np.int8),
        })
        self._act_space = spaces.Discrete(self.core.n_actions)
        self.state_space = spaces.Box(-1.0, 1.0, (self.core.state_size,), dtype=np.float32)

    @functools.cache  # noqa: B019 - PettingZoo wants the same space object every call
    def observation_space(self, agent: str) -> spaces.Space:
        """The same Dict space for every truck."""
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space:
        """Discrete(n_actions) for every truck."""
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Start a shift; unknown ``options`` keys are ignored."""
        self.core.reset(seed)
        self.agents = list(self.possible_agents)
        return self._observations(), {agent: {"deciding": i in self.core.deciding}
                                      for i, agent in enumerate(self.agents)}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        """Actions for the live agents (a missing agent means NOOP)."""
        if not self.agents:
            raise ValueError("the shift has ended; call reset() first")
        masks = self.core.get_avail_actions()
        chosen = np.zeros(self.core.n_agents, dtype=np.int64)
        invalid = {}
        for i, agent in enumerate(self.possible_agents):
            a = int(actions.get(agent, 0))
            chosen[i] = a
            invalid[agent] = not (0 <= a < self.core.n_actions and masks[i, a])
        reward, terminated, truncated, info = self.core.step(chosen)
        agents = self.agents
        obs = self._observations()
        rewards = {agent: reward for agent in agents}
        terminations = {agent: terminated for agent in agents}
        truncations = {agent: truncated for agent in agents}
        deciding = set(self.core.deciding) | set(self.core.planning)
        infos = {agent: {"invalid_action": invalid[agent], "deciding": i in deciding, "dt_s": info["dt_s"]}
                 for i, agent in enumerate(agents)}
        if terminated or truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state for centralised training."""
        return self.core.get_state()

    def kpis(self) -> ShiftResult:
        """The shift's KPIs so far (the full shift once it has ended)."""
        return self.core.kpis()

    def close(self) -> None:
        """Nothing to release."""

    def render(self) -> None:
        """No live rendering; use ``pitfleet simulate --render`` or a trace."""

    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        obs = self.core.get_obs_array()
        masks = self.core.get_avail_actions()
        return {agent: {"observation": obs[i], "action_mask": masks[i]}
                for i, agent in enumerate(self.possible_agents)}


def parallel_env(mine: str | Mine = "moderate", test_set: int | None = None, trucks: int | None = None,
                 config: EnvConfig | None = None, test_sets: list[int] | None = None,
                 **settings: Any) -> MineParallelEnv:
    """A PettingZoo parallel env of a preset or mine file; keyword settings override ``EnvConfig`` fields
    (``preset="learner"`` starts from a named preset)."""
    return MineParallelEnv(mine, test_set, trucks, config, test_sets, **settings)
