"""How much memory a training run needs, estimated before anything is allocated, and the refusal of a run
that will not fit.

Three parts dominate (the estimate errs high, never by orders of magnitude):

* **networks**: parameters x 5 (online, target, gradient, Adam's two moments). The QMIX mixer's first
  hypernetwork maps the global state to ``n_agents x mixer_embed`` weights, and the state itself grows with the
  fleet (16 values per truck), so it grows with the square of ``--trucks``: 2 billion parameters, 8.2 GB for
  the weights alone, at 2,000 trucks.
* **replay**: the episode buffer, ``buffer_mb`` (or one episode, when a single episode is larger).
* **updates**: the work tensors of one update: the sampled batch, the agent network's activations over
  ``batch_size x (window + burn_in + 1) x trucks`` rows (online, target and backward), the mixer's per-step
  hypernetwork outputs and, with ``mixer_attention``, the attention weights (trucks squared per row).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pitfleet.errors import ConfigError
from pitfleet.learn.config import LearnConfig

FLOAT = 4
"""bytes per float32"""
TRAINING_COPIES = 5
"""copies of every parameter during training: online, target, gradient, Adam's first and second moments"""
HEADROOM = 0.9
"""share of the available memory a run may plan to use (the simulator, Python and torch need the rest)"""


@dataclass(frozen=True)
class MemoryEstimate:
    """Bytes a run needs, by part."""

    networks: int
    replay: int
    updates: int

    @property
    def total(self) -> int:
        """All parts together."""
        return self.networks + self.replay + self.updates


def replay_bytes(buffer_mb: float, max_steps: int, n_agents: int, obs_size: int, state_size: int,
                 n_actions: int) -> int:
    """Bytes of ``EpisodeBuffer(buffer_mb, max_steps, ...)`` (at least one episode, as the buffer holds)."""
    t1 = max_steps + 1
    per_episode = (t1 * n_agents * obs_size * 4 + t1 * state_size * 4 + t1 * n_agents * n_actions
                   + max_steps * n_agents * 8 + max_steps * 4 * 4)
    capacity = max(1, int(buffer_mb * 2**20 // per_episode))
    return capacity * per_episode


def parameter_count(cfg: LearnConfig, n_agents: int, obs_size: int, state_size: int, n_actions: int) -> int:
    """Parameters of the agent network and the mixer (closed form, matching ``networks``' layers)."""
    h = cfg.hidden
    inputs = obs_size + (n_actions if cfg.last_action else 0) + (n_agents if cfg.agent_id else 0)
    first = (cfg.gmm_k * cfg.gmm_embed + inputs) * h if cfg.algo == "qmix_gmm" else inputs * h
    agent = first + h + 6 * h * h + 6 * h + h * n_actions + n_actions
    if cfg.site_head:
        agent += (h + 16) * cfg.site_head_width + 2 * cfg.site_head_width
    if cfg.algo not in ("qmix", "qmix_gmm"):
        return agent
    s = state_size + (cfg.attention_dim if cfg.mixer_attention else 0)
    e, he = cfg.mixer_embed, cfg.hypernet_embed

    def hyper(out: int) -> int:
        return s * out + out if cfg.hypernet_layers == 1 else s * he + he + he * out + out

    mixer = hyper(n_agents * e) + hyper(e) + (s * e + e) + (s * e + e + e + 1)
    if cfg.mixer_attention:
        d = cfg.attention_dim
        mixer += h * d + d + 4 * d * d + 4 * d
    return agent + mixer


def estimate_training_memory(cfg: LearnConfig, n_agents: int, obs_size: int, state_size: int, n_actions: int,
                             episode_limit: int | None) -> MemoryEstimate:
    """What a run of ``cfg`` on these env sizes needs.

    Args:
        cfg: the run's settings.
        n_agents, obs_size, state_size, n_actions: the env's sizes.
        episode_limit: the step cap of training episodes, None while it is not known yet (the replay then
            counts as ``buffer_mb``, and whole-episode updates as windows of 64 steps).
    """
    networks = parameter_count(cfg, n_agents, obs_size, state_size, n_actions) * FLOAT * TRAINING_COPIES
    if episode_limit is None:
        replay = int(cfg.buffer_mb * 2**20)
        steps = cfg.window + cfg.burn_in if cfg.window else 64
    else:
        replay = replay_bytes(cfg.buffer_mb, episode_limit, n_agents, obs_size, state_size, n_actions)
        steps = cfg.window + cfg.burn_in if cfg.window else episode_limit
    rows = cfg.batch_size * (steps + 1) * n_agents  # agent-network rows of one update
    batch = 2 * rows * (obs_size * FLOAT + n_actions + 8) + 2 * cfg.batch_size * (steps + 1) * state_size * FLOAT
    inputs = obs_size + n_actions + (n_agents if cfg.agent_id else 0)
    per_row = inputs + 10 * cfg.hidden + 3 * n_actions
    if cfg.site_head:
        per_row += (n_actions - 1) * (16 + 3 * cfg.site_head_width)
    # forward kept for backward, its gradients, the target pass: 1.5 x the forward's tensors, measured as the
    # peak RSS of a CPU run of 100 trucks (simple, defaults): the whole estimate is 4.6 GiB there, 3.3 measured
    agent = 3 * rows * per_row * FLOAT // 2
    mixer = 0
    if cfg.algo in ("qmix", "qmix_gmm"):
        per_step = n_agents * cfg.mixer_embed * 4 + 2 * state_size + 4 * cfg.mixer_embed
        if cfg.mixer_attention:
            per_step += n_agents * cfg.attention_dim * 4 + cfg.attention_heads * n_agents * n_agents
        mixer = 3 * cfg.batch_size * (steps + 1) * per_step * FLOAT
    return MemoryEstimate(networks, replay, batch + agent + mixer)


def available_memory() -> int:
    """Bytes of RAM free for a new allocation (psutil's ``available``)."""
    import psutil

    return int(psutil.virtual_memory().available)


def _gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB"


FIXES = {"networks": ("`trucks`", "lower `trucks` (the QMIX mixer grows with trucks squared) or mixer_embed, or "
                                  "train --algo vdn"),
         "replay": ("buffer_mb", "lower buffer_mb (or `trucks`, hours, episode_limit: one episode must fit)"),
         "updates": ("batch_size", "lower batch_size or window/burn_in (or `trucks`)")}
"""what to lower for each part"""


def check_training_memory(cfg: LearnConfig, n_agents: int, obs_size: int, state_size: int, n_actions: int,
                          episode_limit: int | None, device: torch.device, available: int | None = None,
                          gpu_available: int | None = None) -> MemoryEstimate:
    """Refuse a run whose estimate does not fit the memory available (RAM, and GPU memory on CUDA).

    Args:
        cfg, n_agents, obs_size, state_size, n_actions, episode_limit: see :func:`estimate_training_memory`.
        device: where the networks and updates run (the replay stays in RAM).
        available: bytes of free RAM (default: measured with psutil).
        gpu_available: bytes of free GPU memory (default: measured on CUDA devices).

    Returns:
        The estimate.

    Raises:
        ConfigError: naming the setting that drives the largest part.
    """
    est = estimate_training_memory(cfg, n_agents, obs_size, state_size, n_actions, episode_limit)
    parts = {"networks": est.networks, "replay": est.replay, "updates": est.updates}
    checks = []
    if device.type == "cuda":
        if gpu_available is None:
            gpu_available = int(torch.cuda.mem_get_info(device)[0])
        checks.append(("GPU memory", {"networks": est.networks, "updates": est.updates}, gpu_available))
        checks.append(("memory", {"replay": est.replay}, available if available is not None else available_memory()))
    else:
        checks.append(("memory", parts, available if available is not None else available_memory()))
    for what, need, have in checks:
        total = sum(need.values())
        if total > HEADROOM * have:
            # the networks alone not fitting is the fleet's doing: no batch or buffer setting helps then
            networks_alone = need.get("networks", 0) > HEADROOM * have
            worst = "networks" if networks_alone else max(need, key=lambda k: need[k])
            detail = ", ".join(f"{k} {_gib(v)}" for k, v in need.items())
            setting, fix = FIXES[worst]
            raise ConfigError(f"{setting}: training {n_agents} trucks needs about {_gib(total)} of {what} ({detail}) "
                              f"but {_gib(have)} is available; {fix}")
    return est


__all__ = ["MemoryEstimate", "check_training_memory", "estimate_training_memory", "parameter_count",
           "replay_bytes"]
