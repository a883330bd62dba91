"""``PyMARLEnv``: the env as a PyMARL ``MultiAgentEnv``, built from the keyword arguments PyMARL's registry
passes (``env_REGISTRY[name](**env_args)``).

The PyMARL family's episode runner resets without a seed, steps until ``terminated``, reads the step cap from
the ``episode_limit`` attribute to size its buffer, marks a capped episode with ``info["episode_limit"]`` and
adds up the values of ``info``. So here: ``reset()`` plays the next shift of the env's generator (seeded by
``seed=``), the shift's end and the step cap both return ``terminated = True`` (the cap with
``info["episode_limit"] = True``, so the runner bootstraps it), ``episode_limit`` is the realistic bound the
env truncates at (``EnvConfig.episode_limit``, ``"auto"`` by default), and ``info`` holds numbers only.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np

from pitfleet.env.config import EnvConfig
from pitfleet.env.core import MineDispatchEnv
from pitfleet.env.make import build_config, build_mines
from pitfleet.errors import ConfigError
from pitfleet.sim.kpis import ShiftResult

_OWN = ("mine", "test_set", "test_sets", "trucks", "seed", "preset")


class PyMARLEnv:
    """A shift of a mine as a PyMARL ``MultiAgentEnv`` (reward, terminated, info; masks; a global state).

    Keyword arguments: ``mine`` (a preset name or mine file, default ``moderate``), ``test_set`` (one test set
    of the preset) or ``test_sets`` (a list: each episode plays one, drawn from the env's generator),
    ``trucks`` (rescale the fleet), ``seed`` (seeds the env's generator: the first ``reset()`` plays shift
    ``seed``, later ones continue the generator), ``preset`` (an ``EnvConfig`` preset, e.g. ``learner`` for the
    settings pitfleet's learners train with), and any ``EnvConfig`` field.

    Attributes:
        n_agents: trucks.
        episode_limit: the most steps an episode takes (it is truncated there).

    Raises:
        ConfigError: an unknown keyword (named, with the accepted ones), a bad setting, or
            ``episode_limit=None`` (PyMARL sizes its buffer from the cap, so there must be one).
        MineError: a bad mine or test set.
    """

    def __init__(self, **env_args: Any) -> None:
        accepted = list(_OWN) + [f.name for f in fields(EnvConfig)]
        for key in env_args:
            if key not in accepted:
                raise ConfigError(f"{key}: not an argument of PyMARLEnv; accepted are {', '.join(accepted)}")
        own = {k: env_args.pop(k) for k in _OWN if k in env_args}
        config = build_config(None, {"preset": own.get("preset", "default"), **env_args})
        if config.episode_limit is None:
            raise ConfigError("episode_limit: PyMARL sizes its replay from the step cap; give a number of steps "
                              "or leave it 'auto'")
        mines = build_mines(own.get("mine", "moderate"), own.get("test_set"), own.get("trucks"),
                            own.get("test_sets"))
        self._core = MineDispatchEnv(mines, config)
        self.test_sets: list[int] | None = list(own["test_sets"]) if own.get("test_sets") is not None else None
        self.n_agents: int = self._core.n_agents
        self.n_actions: int = self._core.n_actions
        self.episode_limit: int = self._core.episode_limit
        self._seed: int | None = None
        self._pending: int | None = None
        if own.get("seed") is not None:
            self.seed(own["seed"])

    # --- episode ---------------------------------------------------------------------------------------
    def reset(self) -> tuple[list[np.ndarray], np.ndarray]:
        """Start a shift: the seeded one after ``seed(s)``, else the next of the env's generator; returns
        (observations, state)."""
        seed, self._pending = self._pending, None
        self._core.reset(seed)
        return self.get_obs(), self.get_state()

    def step(self, actions: Any) -> tuple[float, bool, dict[str, Any]]:
        """One action per truck (a list, an array or a tensor); returns (team reward, terminated, info).

        ``terminated`` is True at the shift's end and at the step cap; ``info["episode_limit"]`` tells the cap.
        ``info`` holds numbers only: ``episode_limit``, ``invalid_actions``, ``tons``, ``dt_s``.
        """
        chosen = np.array([int(a) for a in actions], dtype=np.int64)
        reward, terminated, truncated, info = self._core.step(chosen)
        return reward, bool(terminated or truncated), info

    def seed(self, seed: int | None = None) -> int | None:
        """Seed the env's generator (the next ``reset()`` plays shift ``seed``); returns the seed last given.

        Raises:
            ConfigError: not a whole number >= 0.
        """
        if seed is not None:
            if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or seed < 0:
                raise ConfigError(f"seed: must be a whole number >= 0, got {seed!r}")
            self._seed = self._pending = int(seed)
        return self._seed

    def close(self) -> None:
        """Release the shift."""
        self._core.close()

    def render(self) -> None:
        """No live rendering (``pitfleet simulate --render`` draws a shift)."""

    def save_replay(self) -> None:
        """Nothing to save: a shift is replayed from its seed."""

    # --- what the agents see ---------------------------------------------------------------------------
    def get_obs(self) -> list[np.ndarray]:
        """Every truck's observation (float32)."""
        return self._core.get_obs()

    def get_obs_agent(self, agent_id: int) -> np.ndarray:
        """One truck's observation."""
        return self._core.get_obs_agent(agent_id)

    def get_obs_size(self) -> int:
        """Length of a truck's observation."""
        return self._core.get_obs_size()

    def get_state(self) -> np.ndarray:
        """The global state (float32)."""
        return self._core.get_state()

    def get_state_size(self) -> int:
        """Length of the global state."""
        return self._core.get_state_size()

    def get_avail_actions(self) -> list[list[int]]:
        """Every truck's mask (1 = legal); never all zeros."""
        return self._core.get_avail_actions().tolist()

    def get_avail_agent_actions(self, agent_id: int) -> list[int]:
        """One truck's mask."""
        return self._core.get_avail_agent_actions(agent_id).tolist()

    def get_total_actions(self) -> int:
        """Actions per truck."""
        return self._core.get_total_actions()

    def get_env_info(self) -> dict[str, int]:
        """state_shape, obs_shape, n_actions, n_agents and episode_limit, as PyMARL reads them."""
        return {"state_shape": self.get_state_size(), "obs_shape": self.get_obs_size(),
                "n_actions": self.get_total_actions(), "n_agents": self.n_agents, "episode_limit": self.episode_limit}

    def get_stats(self) -> dict[str, float]:
        """PyMARL's parallel runner asks for these; nothing beyond ``info``."""
        return {}

    # --- beyond PyMARL ---------------------------------------------------------------------------------
    def kpis(self) -> ShiftResult:
        """The shift's KPIs so far (the full shift once it has ended)."""
        return self._core.kpis()

    @property
    def test_set(self) -> int | None:
        """The test set of the episode being played when built with ``test_sets`` (else None)."""
        return self.test_sets[self._core.mine_index] if self.test_sets is not None else None

    @property
    def core(self) -> MineDispatchEnv:
        """The ``MineDispatchEnv`` underneath."""
        return self._core
