"""A trained policy: the agent network of a checkpoint, acting on observations and masks (no mixer)."""

from __future__ import annotations

from collections.abc import MutableMapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from pitfleet.env import EnvConfig, MineDispatchEnv
from pitfleet.errors import PitfleetError, one_line
from pitfleet.learn.checkpoint import CheckpointError, checkpoint_spec, load_checkpoint
from pitfleet.learn.config import saved_config
from pitfleet.learn.learner import gate_to_prior, make_agent
from pitfleet.learn.traces import MAX_TRACED_HOURS, Diverged, Recorder, Replayer, ShiftTrace, trace_name

if TYPE_CHECKING:
    from pitfleet.sim import ShiftResult


class LearnedPolicy:
    """``act(obs, masks) -> actions`` for a whole fleet, step by step (the GRU state is kept between calls).

    Args:
        checkpoint: a loaded checkpoint dict (see ``load``).
        source: where it came from, for messages.
    """

    def __init__(self, checkpoint: dict[str, Any], source: str = "checkpoint") -> None:
        self.source = source
        self.replayed = 0
        """shifts ``run_episode`` replayed from a trace to the end"""
        self.simulated = 0
        """shifts ``run_episode`` played with the env's own dispatcher (or without one)"""
        self.cfg = saved_config(checkpoint["config"], source=source)
        self.spec = checkpoint_spec(checkpoint, source)
        """the env the policy was trained on"""
        spec = self.spec
        self.obs_size, self.n_actions, self.n_agents = spec.obs_size, spec.n_actions, spec.n_agents
        self.sites = list(spec.sites)
        self.env_settings = checkpoint["env_config"]
        if not isinstance(self.env_settings, dict):
            raise TypeError("env_config must be a table")
        self.suggest: str = str(self.env_settings.get("suggest", "") or "")
        """the dispatcher whose suggestions the policy was trained to read (empty: none)"""
        self.name = f"{self.cfg.algo}:{Path(source).name}"
        self.obs_features = None if spec.obs_features is None else list(spec.obs_features)
        self.agent = make_agent(self.cfg, spec)
        self.agent.load_state_dict(checkpoint["learner"]["agent"])
        self.agent.eval()
        self.agent.freeze()  # a policy's weights never change: precompute for speed
        self._h: torch.Tensor | None = None
        self._last = np.zeros(0, dtype=np.int64)
        self._inputs = np.zeros((0, 0), dtype=np.float32)

    @classmethod
    def load(cls, path: str | Path) -> LearnedPolicy:
        """Load the policy of a checkpoint file."""
        return cls.from_checkpoint(load_checkpoint(path), str(path))

    @classmethod
    def from_checkpoint(cls, data: dict[str, Any], path: str) -> LearnedPolicy:
        """The policy of a checkpoint already loaded; an incomplete one is a CheckpointError."""
        try:
            return cls(data, str(path))
        except CheckpointError:
            raise
        except (KeyError, RuntimeError, TypeError, ValueError, PitfleetError) as err:
            raise CheckpointError(f"checkpoint: {path} is incomplete ({type(err).__name__}: {err}); "
                                  "use another checkpoint") from None

    def check_env(self, env: MineDispatchEnv) -> None:
        """Raise CheckpointError if the env's spec differs from the one it was trained on (in its observation
        size, actions or sites; in its trucks too when the policy reads agent ids)."""
        names = ("obs_size", "n_actions", "sites") + (("n_agents",) if self.cfg.agent_id else ())
        say = {"obs_size": lambda now, was: f"observation size {now} (trained {was})",
               "n_actions": lambda now, was: f"{now} actions (trained {was})",
               "sites": lambda now, was: f"sites {''.join(now)} (trained {''.join(was)})",
               "n_agents": lambda now, was: f"{now} trucks (trained with agent ids for {was})"}
        trained, now = self.spec.obs_features, env.spec.obs_features
        if trained is not None and now is not None and ("node_x" in trained) != ("node_x" in now):
            kinds = ("a road-graph", "a grid") if "node_x" in trained else ("a grid", "a road-graph")
            raise CheckpointError(f"checkpoint: {self.source} was trained on {kinds[0]} mine and {env.mine.name} is "
                                  f"{kinds[1]} mine (another observation layout); train a policy on this kind of mine")
        problems = [say[name](now, was) for name, now, was in env.spec.differences(self.spec, names)]
        if problems:
            raise CheckpointError(f"checkpoint: {self.source} does not fit mine {env.mine.name}: "
                                  f"{'; '.join(problems)}; evaluate it on a mine like the one it was trained on")

    def make_env(self, mine, hours: float, suggester: Any = None) -> MineDispatchEnv:
        """An env of ``mine`` with the settings the policy was trained with (and ``hours``).

        Args:
            mine: the mine to dispatch.
            hours: shift length.
            suggester: a new dispatcher named by ``self.suggest`` when the policy was trained with heuristic
                guidance in its observation (the caller makes it: ``learn`` does not import ``dispatch``).
        """
        if self.suggest and suggester is None:
            raise CheckpointError(f"checkpoint: {self.source} reads {self.suggest!r} suggestions; pass that "
                                  "dispatcher to make_env")
        settings = {k: v for k, v in self.env_settings.items() if k in EnvConfig.__dataclass_fields__}
        settings.update(hours=hours, episode_limit=None, strict=False)
        try:
            config = EnvConfig(**settings)
        except (TypeError, ValueError, PitfleetError) as err:
            raise CheckpointError(f"checkpoint: {self.source} has unusable env settings ({one_line(str(err))}); "
                                  "use another checkpoint") from None
        env = MineDispatchEnv(mine, config, suggest=suggester if self.suggest else None)
        self.check_env(env)
        return env

    def reset(self, n_agents: int) -> None:
        """Start an episode for a fleet of ``n_agents`` trucks."""
        self._h = self.agent.initial_state(n_agents)
        self._last = np.full(n_agents, -1, dtype=np.int64)
        extra = (self.n_actions if self.cfg.last_action else 0) + (n_agents if self.cfg.agent_id else 0)
        self._inputs = np.zeros((n_agents, self.obs_size + extra), dtype=np.float32)
        if self.cfg.agent_id:
            self._inputs[:, self.obs_size + extra - n_agents:] = np.eye(n_agents, dtype=np.float32)

    @property
    def fleet_size(self) -> int | None:
        """The fleet the acting state is sized for (None before ``reset``)."""
        return None if self._h is None else int(self._h.shape[0])

    def memory(self) -> tuple[torch.Tensor | None, np.ndarray]:
        """The acting state between calls (every truck's GRU state, its last action), for ``restore``."""
        return self._h, self._last.copy()

    def restore(self, memory: tuple[torch.Tensor | None, np.ndarray]) -> None:
        """Go back to an acting state taken by ``memory`` (``act`` never changes one in place)."""
        self._h, self._last = memory[0], memory[1].copy()

    def agent_inputs(self, obs: np.ndarray) -> np.ndarray:
        """The agent network's inputs for observations (n, obs) after the actions taken so far: the same
        vector as ``learner.build_inputs``, filled into one buffer in numpy (a few microseconds; the torch
        version's one-hot and concatenation kernels cost a tenth of a fleet decision)."""
        if self._h is None or self._h.shape[0] != obs.shape[0]:
            self.reset(obs.shape[0])
        inputs = self._inputs
        inputs[:, :self.obs_size] = obs
        if self.cfg.last_action:
            onehot = inputs[:, self.obs_size:self.obs_size + self.n_actions]
            onehot.fill(0.0)
            taken = np.flatnonzero(self._last >= 0)
            onehot[taken, self._last[taken]] = 1.0
        return inputs

    @torch.no_grad()
    def act(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        """Greedy legal actions (n,) from observations (n, obs) and masks (n, actions)."""
        inputs = torch.from_numpy(self.agent_inputs(obs))
        q, self._h = self.agent(inputs, self._h)
        q_np = q.numpy()
        if self.cfg.prior_gate > 0 and self.agent.prior is not None:
            prior_q = self.agent.prior(inputs[:, :self.agent.obs_size]).numpy()
            q_np = gate_to_prior(q_np, prior_q, masks, self.cfg.prior_gate)
        actions = np.where(masks != 0, q_np, -np.inf).argmax(axis=-1)  # masked_argmax, in numpy
        self._last = actions
        return actions

    def run_episode(self, env: MineDispatchEnv, seed: int,
                    traces: MutableMapping[str, ShiftTrace] | None = None) -> ShiftResult:
        """One greedy shift through the env; returns its KPIs.

        With ``traces`` (a :class:`~pitfleet.learn.traces.TraceStore`) and an env that asks a suggesting
        dispatcher, a shift with a trace is replayed with the trace's answers in place of the dispatcher's
        while the policy's actions are the trace's (the same shift, at the simulator's cost alone), and played
        anew at the first action that differs; a shift played anew leaves its trace there. :attr:`replayed`
        and :attr:`simulated` count the shifts each way.
        """
        if traces is None or env.suggest is None or env.config.hours > MAX_TRACED_HOURS:
            self.simulated += 1
            return self._play(env, seed, None, None)
        name = trace_name(env, seed)
        trace = traces.get(name)
        if trace is not None:
            suggester = env.suggest
            env.suggest = Replayer(trace.calls)
            try:
                result = self._play(env, seed, trace.actions, None)
            except Diverged:
                result = None
            finally:
                env.suggest = suggester
            if result is not None:
                self.replayed += 1
                return result
            traces.pop(name, None)
        self.simulated += 1
        recorder = Recorder(env.suggest)
        env.suggest = recorder
        taken: list[np.ndarray] = []
        try:
            result = self._play(env, seed, None, taken)
        finally:
            env.suggest = recorder.inner
        traces[name] = ShiftTrace(np.stack(taken) if taken else np.zeros((0, env.n_agents), dtype=np.int16),
                                  recorder.calls)
        return result

    def _play(self, env: MineDispatchEnv, seed: int, trace: np.ndarray | None,
              taken: list[np.ndarray] | None) -> ShiftResult:
        """The shift's steps; with ``trace``, :class:`Diverged` at the first action that is not the trace's;
        with ``taken``, each step's actions appended to it."""
        env.reset(seed)
        self.reset(env.n_agents)
        step = 0
        while True:
            actions = self.act(env.get_obs_array(), env.get_avail_actions())
            if trace is not None and (step >= len(trace) or not np.array_equal(trace[step], actions)):
                raise Diverged
            if taken is not None:
                taken.append(actions.astype(np.int16))
            step += 1
            _, terminated, truncated, _ = env.step(actions)
            if terminated or truncated:
                return env.kpis(self.name)
