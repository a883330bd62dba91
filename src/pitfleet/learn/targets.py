"""Bootstrapped targets over padded episodes: one-step and TD(lambda), per-step or semi-MDP discounts."""

from __future__ import annotations

import torch


def td_lambda_targets(rewards: torch.Tensor, terminated: torch.Tensor, filled: torch.Tensor,
                      next_values: torch.Tensor, discounts: torch.Tensor, lam: float) -> torch.Tensor:
    """Targets y_t for every step of a batch of padded episodes.

    ``y_t = r_t + g_t (1 - term_t) [(1 - lam) V_{t+1} + lam y_{t+1}]``, where the recursion stops at the last
    filled step of an episode (there y_t bootstraps on V_{t+1} alone, so a truncated episode bootstraps and a
    terminated one does not). ``lam = 0`` gives the one-step target.

    Args:
        rewards: (batch, T) rewards.
        terminated: (batch, T) 1 where the step ended the episode by termination.
        filled: (batch, T) 1 on real steps, 0 on padding.
        next_values: (batch, T) target value of the state after each step.
        discounts: (batch, T) discount of each step (gamma, or gamma ** (dt / unit)).
        lam: lambda in [0, 1].

    Returns:
        (batch, T) targets (0 on padding).
    """
    _, steps = rewards.shape
    out = torch.zeros_like(rewards)
    alive = 1.0 - terminated
    # "does step t+1 exist": the recursion may only look ahead inside the episode
    has_next = torch.zeros_like(filled)
    has_next[:, :-1] = filled[:, 1:]
    running = next_values[:, -1]
    for t in range(steps - 1, -1, -1):
        ahead = lam * has_next[:, t] * running + (1.0 - lam * has_next[:, t]) * next_values[:, t]
        running = rewards[:, t] + discounts[:, t] * alive[:, t] * ahead
        out[:, t] = running * filled[:, t]
    return out
