"""The update: Q-learning over padded windows of episodes (or whole episodes, ``window = 0``) with a mixer
(QMIX, GMM-QMIX, VDN) or none (independent DQN).

All time steps of a batch go through the agent's input and output layers, the mixer and the loss at once;
only the GRU steps through time. ``benchmarks/train_throughput.py`` compares it with a per-time-step loop in
the PyMARL style.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from pitfleet.env.spec import EnvSpec
from pitfleet.errors import ConfigError
from pitfleet.learn.config import LearnConfig
from pitfleet.learn.networks import (
    SITE_FEATURES,
    AgentNetwork,
    FeedForwardAgent,
    QMixer,
    ResidualPrior,
    SiteHead,
    SuggestionPrior,
    VDNMixer,
    masked_argmax,
)
from pitfleet.learn.targets import td_lambda_targets


def agent_input_size(cfg: LearnConfig, spec: EnvSpec) -> int:
    """Length of the agent network's input: observation, last action one-hot, agent id one-hot."""
    return spec.obs_size + (spec.n_actions if cfg.last_action else 0) + (spec.n_agents if cfg.agent_id else 0)


def build_inputs(cfg: LearnConfig, obs: torch.Tensor, last_actions: torch.Tensor, n_actions: int) -> torch.Tensor:
    """Agent inputs from observations (..., n, obs) and previous actions (..., n) (-1 = none yet)."""
    parts = [obs]
    if cfg.last_action:
        onehot = F.one_hot(last_actions.clamp(min=0), n_actions).to(obs.dtype)
        parts.append(onehot * (last_actions >= 0).unsqueeze(-1).to(obs.dtype))
    if cfg.agent_id:
        n = obs.shape[-2]
        eye = torch.eye(n, dtype=obs.dtype, device=obs.device)
        parts.append(eye.expand(*obs.shape[:-2], n, n))
    return torch.cat(parts, dim=-1)


def site_head_for(cfg: LearnConfig, spec: EnvSpec) -> SiteHead | None:
    """The site head of a dispatch-mode action space (None when off, or when actions are not site x route).

    It finds each site's features by name (``spec.obs_features``); ``spec.k_routes`` is the routes per site of
    the action space (0: not a site x route space, e.g. grid mode; None: inferred from the sizes, for
    checkpoints that do not record it).
    """
    n_actions, obs_features, sites, k_routes = spec.n_actions, spec.obs_features, spec.sites, spec.k_routes
    if not cfg.site_head or not obs_features or not sites or k_routes == 0:
        return None
    if k_routes is None:
        if (n_actions - 1) % len(sites):
            return None
        k_routes = (n_actions - 1) // len(sites)
    if n_actions != 1 + len(sites) * k_routes:
        return None
    k = k_routes
    names = {name: i for i, name in enumerate(obs_features)}
    per_site = [f for f in SITE_FEATURES if all(f"{f}_{s}" in names for s in sites) and f != "suggest"]
    if not per_site:
        return None
    index, extra = [], []
    for s in sites:
        for r in range(k):
            row = [names[f"{f}_{s}"] for f in per_site]
            if f"suggest_{s}_route{r}" in names:  # heuristic guidance: is this very action the suggestion
                row.append(names[f"suggest_{s}_route{r}"])
            if f"prior_{s}_route{r}" in names:  # the heuristic's cost of this very action
                row.append(names[f"prior_{s}_route{r}"])
            index.append(row)
            extra.append([1.0 if j == r else 0.0 for j in range(k)])
    if len({len(row) for row in index}) != 1:
        return None
    return SiteHead(cfg.hidden, torch.tensor(index), torch.tensor(extra), cfg.site_head_width)


def prior_for(cfg: LearnConfig, spec: EnvSpec) -> ResidualPrior | None:
    """The residual prior of ``cfg.prior`` (None when ``none``): it reads each action's cost feature
    (``prior_noop``, ``prior_{site}_route{r}``) from the observation by name.

    Raises:
        ConfigError: the observation lacks those features (an env without ``prior_features``).
    """
    if cfg.prior == "none":
        return None
    names = {name: i for i, name in enumerate(spec.obs_features or ())}
    if cfg.prior == "suggest":
        hints = [i for name, i in names.items() if name.startswith("suggest_")]
        if len(hints) != spec.n_actions - 1:
            raise ConfigError(f"prior: \"suggest\" needs the env's suggestion features (suggest_<action>) for "
                              f"every action; build the env with a suggester ({cfg.suggest!r}: train(..., "
                              "make_suggester=...) does)")
        return SuggestionPrior(torch.tensor(sorted(hints)), cfg.prior_beta)
    k = spec.k_routes
    if k is None and spec.sites and (spec.n_actions - 1) % len(spec.sites) == 0:
        k = (spec.n_actions - 1) // len(spec.sites)
    wanted = ["prior_noop"] + [f"prior_{s}_route{r}" for s in spec.sites for r in range(k or 0)]
    if not k or len(wanted) != spec.n_actions or any(name not in names for name in wanted):
        raise ConfigError(f"prior: {cfg.prior!r} needs the env's heuristic cost features (prior_noop, "
                          "prior_<site>_route<r>) in the observation; build the env with "
                          f"prior_features = {cfg.prior!r} (LearnConfig.env_config does)")
    return ResidualPrior(torch.tensor([names[name] for name in wanted]), cfg.prior_beta)


def make_agent(cfg: LearnConfig, spec: EnvSpec) -> AgentNetwork:
    """The agent network of ``cfg.algo``: plain, or (``qmix_gmm``) behind a GMM posterior encoder; recurrent
    (``AgentNetwork``) or, with ``cfg.agent = "mlp"``, feed-forward (``FeedForwardAgent``).

    Args:
        cfg: the run's settings.
        spec: the env's shape; ``qmix_gmm`` picks ``cfg.gmm_features`` from ``spec.obs_features`` by name, the
            site head each site's features (and ``spec.sites``, ``spec.k_routes``).

    Raises:
        ConfigError: a GMM feature, or a prior's cost feature, is not in the observation.
    """
    size = agent_input_size(cfg, spec)
    encoder = None
    if cfg.algo == "qmix_gmm":
        from pitfleet.learn.gmm import GMMEncoder, feature_indices

        if spec.obs_features is None:
            raise ValueError("qmix_gmm needs the observation's feature names")
        encoder = GMMEncoder(size, spec.obs_size, feature_indices(list(spec.obs_features), cfg.gmm_features),
                             cfg.gmm_k, cfg.gmm_embed, cfg.gmm_encoder, cfg.gmm_covariance)
    network = FeedForwardAgent if cfg.agent == "mlp" else AgentNetwork
    return network(size, cfg.hidden, spec.n_actions, encoder, site_head_for(cfg, spec), spec.obs_size,
                   prior_for(cfg, spec), shared_head=cfg.action_head == "shared")


def site_rows(avail: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """(B, T+1, n) bool: the steps and trucks of a batch whose Q values of actions other than NOOP enter the
    loss: some such action is legal there (it can be chosen, or be the target's best) or was taken.

    Everywhere else only NOOP's Q counts (the only legal action: a truck that is not deciding, padding), and
    the site head, which scores the other actions and gives NOOP nothing, can be left out.

    Args:
        avail: (B, T+1, n, A) legal actions.
        actions: (B, T, n) the actions taken.
    """
    rows = avail[..., 1:].any(dim=-1)
    rows[:, :-1] |= actions != 0
    return rows


class Learner:
    """Networks, optimiser and the update rule of one run.

    Args:
        cfg: the run's settings.
        spec: the env's shape (``env.spec``): sizes, and the feature names and sites ``qmix_gmm`` and the site
            head find their inputs by.
        device: torch device.
    """

    def __init__(self, cfg: LearnConfig, spec: EnvSpec, device: torch.device) -> None:
        self.cfg = cfg
        self.spec = spec
        self.n_agents, self.obs_size = spec.n_agents, spec.obs_size
        self.state_size, self.n_actions = spec.state_size, spec.n_actions
        self.device = device
        self.agent = make_agent(cfg, spec).to(device)
        self.mixer: nn.Module | None
        if cfg.algo in ("qmix", "qmix_gmm"):
            self.mixer = QMixer(spec, cfg).to(device)
        elif cfg.algo == "vdn":
            self.mixer = VDNMixer().to(device)
        else:
            self.mixer = None
        self.target_agent = copy.deepcopy(self.agent)
        self.target_mixer = copy.deepcopy(self.mixer)
        params = list(self.agent.parameters()) + (list(self.mixer.parameters()) if self.mixer else [])
        self.params = params
        self.optimizer = torch.optim.Adam(params, lr=cfg.lr)
        self.updates = 0
        self.reward_count, self.reward_mean, self.reward_m2 = 0, 0.0, 0.0

    # --- the update ------------------------------------------------------------------------------------
    def q_values(self, network: AgentNetwork, obs: torch.Tensor, actions: torch.Tensor,
                 last0: torch.Tensor | None = None) -> torch.Tensor:
        """Q of every action at every step: obs (B, T+1, n, obs), actions (B, T, n) -> (B, T+1, n, A).

        ``last0`` (B, n): each truck's action before the first step (-1 or None at an episode's start).
        """
        return self.q_values_with_states(network, obs, actions, last0)[0]

    def q_values_with_states(self, network: AgentNetwork, obs: torch.Tensor, actions: torch.Tensor,
                             last0: torch.Tensor | None = None, site_rows: torch.Tensor | None = None
                             ) -> tuple[torch.Tensor, torch.Tensor]:
        """``q_values`` and the agents' recurrent outputs (B, T+1, n, hidden), the mixer's attention input."""
        correction, prior, states = self.q_parts(network, obs, actions, last0, site_rows)
        return (correction if prior is None else correction + prior), states

    def q_parts(self, network: AgentNetwork, obs: torch.Tensor, actions: torch.Tensor,
                last0: torch.Tensor | None = None, site_rows: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """The network's own Q (the correction, with a prior) and the prior's Q (None without one), each
        (B, T+1, n, A), and the agents' recurrent outputs (B, T+1, n, hidden).

        ``site_rows`` (B, T+1, n) bool: where the site head scores actions (see ``AgentNetwork.unroll_parts``;
        None: everywhere)."""
        batch, t1, n, _ = obs.shape
        last = torch.full((batch, t1, n), -1, dtype=torch.long, device=obs.device)
        last[:, 1:] = actions
        if last0 is not None:
            last[:, 0] = last0
        inputs = build_inputs(self.cfg, obs, last, self.n_actions)  # (B, T+1, n, in)
        inputs = inputs.permute(1, 0, 2, 3).reshape(t1, batch * n, -1)
        rows = None if site_rows is None else site_rows.permute(1, 0, 2).reshape(t1, batch * n)
        q, prior, states = network.unroll_parts(inputs, network.initial_state(batch * n, obs.device), rows)

        def shaped(x: torch.Tensor) -> torch.Tensor:
            return x.view(t1, batch, n, -1).permute(1, 0, 2, 3)

        return shaped(q), (None if prior is None else shaped(prior)), shaped(states)

    def _scale_rewards(self, rewards: torch.Tensor, filled: torch.Tensor) -> torch.Tensor:
        if not self.cfg.standardise_rewards:
            return rewards
        real = rewards[filled > 0].double().cpu().numpy()
        for x in real:  # Welford's running variance
            self.reward_count += 1
            delta = x - self.reward_mean
            self.reward_mean += delta / self.reward_count
            self.reward_m2 += delta * (x - self.reward_mean)
        std = math.sqrt(self.reward_m2 / max(1, self.reward_count - 1)) if self.reward_count > 1 else 1.0
        return rewards / max(std, 1e-6)

    def loss(self, batch: dict[str, np.ndarray], env_steps: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
        """Masked TD loss of a batch of episodes (padding and steps after the end excluded), plus with a
        residual prior the L2 penalty on the correction and the annealed margin loss (``env_steps``: the
        run's env steps so far, which the margin's weight falls with)."""
        cfg, dev = self.cfg, self.device
        obs = torch.as_tensor(batch["obs"], device=dev)
        state = torch.as_tensor(batch["state"], device=dev)
        avail = torch.as_tensor(batch["avail"], device=dev).long()
        actions = torch.as_tensor(batch["actions"], device=dev)
        rewards = torch.as_tensor(batch["rewards"], device=dev)
        terminated = torch.as_tensor(batch["terminated"], device=dev)
        filled = torch.as_tensor(batch["filled"], device=dev)
        dt = torch.as_tensor(batch["dt"], device=dev)
        last0 = torch.as_tensor(batch["last0"], device=dev) if "last0" in batch else None
        # Padding rows have no legal action; give them NOOP so maxima stay finite (they never enter the loss).
        avail = avail.clone()
        avail[..., 0] = torch.where(avail.sum(-1) == 0, torch.ones_like(avail[..., 0]), avail[..., 0])

        rows = site_rows(avail, actions) if self.agent.site_head is not None else None
        correction, prior, embeds = self.q_parts(self.agent, obs, actions, last0, rows)
        q = correction if prior is None else correction + prior
        chosen = q[:, :-1].gather(-1, actions.unsqueeze(-1)).squeeze(-1)  # (B, T, n)
        if cfg.td_weight > 0:
            with torch.no_grad():
                target_q, target_embeds = self.q_values_with_states(self.target_agent, obs, actions, last0, rows)
                target_q = target_q[:, 1:]
                if cfg.target_policy == "prior":
                    assert prior is not None
                    best = masked_argmax(prior[:, 1:].detach(), avail[:, 1:])  # the heuristic's next action
                    next_q = target_q.gather(-1, best.unsqueeze(-1)).squeeze(-1)
                elif cfg.double_q:
                    best = masked_argmax(q[:, 1:].detach(), avail[:, 1:])
                    next_q = target_q.gather(-1, best.unsqueeze(-1)).squeeze(-1)
                else:
                    next_q = target_q.masked_fill(avail[:, 1:] == 0, float("-inf")).max(dim=-1).values
            discounts = (torch.full_like(rewards, cfg.gamma) if cfg.discount == "step"
                         else cfg.gamma ** (dt / cfg.time_unit_s))
            rewards = self._scale_rewards(rewards, filled)
            if self.mixer is not None:
                assert self.target_mixer is not None
                attend = self.cfg.mixer_attention
                chosen_tot = self.mixer(chosen, state[:, :-1], embeds[:, :-1] if attend else None)
                with torch.no_grad():
                    next_tot = self.target_mixer(next_q, state[:, 1:], target_embeds[:, 1:] if attend else None)
                targets = td_lambda_targets(rewards, terminated, filled, next_tot, discounts, cfg.td_lambda)
                td = (chosen_tot - targets) * filled
                denominator = filled.sum()
            else:
                # independent learners: every truck learns from the team reward on its own Q
                n = self.n_agents
                per_agent = lambda x: x.unsqueeze(-1).expand(-1, -1, n).permute(0, 2, 1).reshape(-1, x.shape[1])  # noqa: E731
                flat_next = next_q.permute(0, 2, 1).reshape(-1, next_q.shape[1])
                targets = td_lambda_targets(per_agent(rewards), per_agent(terminated), per_agent(filled), flat_next,
                                            per_agent(discounts), cfg.td_lambda)
                td = (chosen.permute(0, 2, 1).reshape(-1, chosen.shape[1]) - targets) * per_agent(filled)
                denominator = per_agent(filled).sum()
            loss = (td ** 2).sum() / denominator.clamp(min=1.0)
        else:  # distillation alone: no target-network pass and no TD targets (their loss would be weighted 0)
            loss = torch.zeros((), device=dev)
        stats = {"loss": float(loss.detach()), "q_taken": float((chosen.detach().mean(-1) * filled).sum()
                                                                 / filled.sum().clamp(min=1.0))}
        loss = cfg.td_weight * loss
        if prior is not None:
            teacher = torch.as_tensor(batch["teacher"], device=dev) if "teacher" in batch else None
            loss = loss + self._prior_losses(correction[:, :-1], prior[:, :-1], q[:, :-1], avail[:, :-1], filled,
                                             env_steps, stats, teacher)
        return loss, stats

    def _prior_losses(self, correction: torch.Tensor, prior: torch.Tensor, q: torch.Tensor, avail: torch.Tensor,
                      filled: torch.Tensor, env_steps: int, stats: dict[str, float],
                      teacher: torch.Tensor | None = None) -> torch.Tensor:
        """``prior_l2`` x the mean squared correction over the legal actions of the trained steps, plus the
        DQfD margin loss towards the expert's action (weight annealed from 1 to 0 over ``prior_margin_steps``)
        over the steps where a truck had a choice. The expert is the teacher where ``teacher`` (B, T, n)
        labels a legal action (>= 0), else the prior's choice. (B, T, n, A) tensors, ``filled`` (B, T)."""
        cfg = self.cfg
        legal = avail.to(correction.dtype) * filled[..., None, None]
        squares = (correction ** 2 * legal).sum() / legal.sum().clamp(min=1.0)
        stats["correction_rms"] = float(squares.detach().sqrt())
        loss = cfg.prior_l2 * squares
        weight = max(0.0, 1.0 - env_steps / cfg.prior_margin_steps) if cfg.prior_margin > 0 else 0.0
        if weight > 0:
            expert = masked_argmax(prior.detach(), avail)  # the heuristic's choice
            if teacher is not None:
                labelled = teacher >= 0
                legal = avail.gather(-1, teacher.clamp(min=0).unsqueeze(-1)).squeeze(-1) > 0
                taught = labelled & legal
                expert = torch.where(taught, teacher, expert)
                stats["taught"] = float(taught.sum())
            margins = cfg.prior_margin * (1.0 - F.one_hot(expert, q.shape[-1]).to(q.dtype))
            best = (q + margins).masked_fill(avail == 0, float("-inf")).max(dim=-1).values
            gap = best - q.gather(-1, expert.unsqueeze(-1)).squeeze(-1)
            choice = (avail.sum(-1) > 1).to(q.dtype) * filled[..., None]
            margin_loss = (gap * choice).sum() / choice.sum().clamp(min=1.0)
            stats["margin_loss"] = float(margin_loss.detach())
            loss = loss + weight * margin_loss
        return loss

    def update(self, batch: dict[str, np.ndarray], env_steps: int = 0) -> dict[str, float]:
        """One gradient step on a batch; updates the targets on schedule (``env_steps``: see ``loss``)."""
        loss, stats = self.loss(batch, env_steps)
        self.optimizer.zero_grad()
        loss.backward()
        stats["grad_norm"] = float(nn.utils.clip_grad_norm_(self.params, self.cfg.grad_clip))
        self.optimizer.step()
        self.updates += 1
        if self.cfg.target_update == "hard":
            if self.updates % self.cfg.target_interval == 0:
                self.sync_targets()
        else:
            self._soft_update()
        return stats

    def sync_targets(self) -> None:
        """Copy the online networks into the targets."""
        self.target_agent.load_state_dict(self.agent.state_dict())
        if self.mixer is not None and self.target_mixer is not None:
            self.target_mixer.load_state_dict(self.mixer.state_dict())

    def _soft_update(self) -> None:
        tau = self.cfg.tau
        pairs: list[tuple[nn.Module, nn.Module]] = [(self.target_agent, self.agent)]
        if self.mixer is not None and self.target_mixer is not None:
            pairs.append((self.target_mixer, self.mixer))
        with torch.no_grad():
            for target, online in pairs:
                for tp, p in zip(target.parameters(), online.parameters(), strict=True):
                    tp.mul_(1 - tau).add_(p, alpha=tau)

    # --- checkpoints -----------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Networks, targets, optimiser and counters."""
        return {
            "agent": self.agent.state_dict(), "target_agent": self.target_agent.state_dict(),
            "mixer": self.mixer.state_dict() if self.mixer is not None else None,
            "target_mixer": self.target_mixer.state_dict() if self.target_mixer is not None else None,
            "optimizer": self.optimizer.state_dict(), "updates": self.updates,
            "reward_stats": (self.reward_count, self.reward_mean, self.reward_m2),
        }

    def load_state_dict(self, data: dict) -> None:
        """Restore from ``state_dict``."""
        self.agent.load_state_dict(data["agent"])
        self.target_agent.load_state_dict(data["target_agent"])
        if self.mixer is not None and self.target_mixer is not None:
            self.mixer.load_state_dict(data["mixer"])
            self.target_mixer.load_state_dict(data["target_mixer"])
        self.optimizer.load_state_dict(data["optimizer"])
        self.updates = int(data["updates"])
        self.reward_count, self.reward_mean, self.reward_m2 = data["reward_stats"]


def gate_to_prior(q: np.ndarray, prior_q: np.ndarray, avail: np.ndarray, gate: float) -> np.ndarray:
    """Q values (..., n_actions) with ``gate`` added to the prior's own legal choice, so a greedy choice
    departs from the heuristic only where the learned Q of another action is higher by more than ``gate``
    (``LearnConfig.prior_gate``). A new array; ``q`` is not changed. ``gate`` 0 returns ``q`` itself."""
    if gate <= 0:
        return q
    choice = np.where(avail > 0, prior_q, -np.inf).argmax(axis=-1)
    gated = q.copy()
    np.put_along_axis(gated, choice[..., None], np.take_along_axis(q, choice[..., None], -1) + gate, -1)
    return gated


def select_actions(q: np.ndarray, avail: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
    """Epsilon-greedy over (..., n_actions) Q values; both the greedy and the random choice respect masks."""
    masked = np.where(avail > 0, q, -np.inf)
    greedy = masked.argmax(axis=-1)
    if epsilon <= 0:
        return greedy
    scores = np.where(avail > 0, rng.random(avail.shape), -1.0)  # uniform among legal actions
    random = scores.argmax(axis=-1)
    explore = rng.random(greedy.shape) < epsilon
    return np.where(explore, random, greedy)
