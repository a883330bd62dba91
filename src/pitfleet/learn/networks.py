"""Agent network shared by all trucks, and the mixers: QMIX (hypernetworks, monotone) and VDN (sum)."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class AgentNetwork(nn.Module):
    """Linear -> ReLU -> GRU cell -> Linear: one Q value per action, one network for every truck.

    The recurrent layer is ``nn.GRU`` with one layer: stepped one time step at a time it is exactly a GRU
    cell, and over a whole sequence (training) torch runs the recurrence in one fused call, which is what
    makes the update faster than a Python loop over time steps.

    Args:
        input_size: observation (+ last action one-hot, + agent id one-hot) length.
        hidden: width of the layers and of the GRU state.
        n_actions: actions per truck.
        encoder: a module in front of the first layer (GMM-QMIX's ``GMMEncoder``) with an ``out_size``; None
            feeds the input straight in.
    """

    def __init__(self, input_size: int, hidden: int, n_actions: int, encoder: nn.Module | None = None) -> None:
        super().__init__()
        self.hidden = hidden
        self.encoder = encoder
        self.fc1 = nn.Linear(int(getattr(encoder, "out_size")) if encoder is not None else input_size, hidden)  # noqa: B009
        self.rnn = nn.GRU(hidden, hidden)
        self.fc2 = nn.Linear(hidden, n_actions)

    def initial_state(self, batch: int, device: torch.device | str = "cpu") -> torch.Tensor:
        """Zero GRU state for ``batch`` trucks."""
        return torch.zeros(batch, self.hidden, device=device)

    def forward(self, inputs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step: (batch, input) and (batch, hidden) -> (Q (batch, actions), new hidden)."""
        if self.encoder is not None:
            inputs = self.encoder(inputs)
        out, h_new = self.rnn(F.relu(self.fc1(inputs)).unsqueeze(0), h.unsqueeze(0))
        return self.fc2(out[0]), h_new[0]

    def unroll(self, inputs: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """Whole sequences: (time, batch, input) -> Q (time, batch, actions)."""
        if self.encoder is not None:
            inputs = self.encoder(inputs)
        out, _ = self.rnn(F.relu(self.fc1(inputs)), h.unsqueeze(0))
        return self.fc2(out)


class QMixer(nn.Module):
    """Monotonic mixing network: Q_tot = w_final . ELU(W1 q + b1) + V(s), with W1, w_final = |hypernet(s)|.

    Args:
        n_agents: trucks.
        state_size: global state length.
        embed: mixing width.
        hypernet_layers: 1 (linear) or 2 (Linear -> ReLU -> Linear) hypernetworks.
        hypernet_embed: hidden width of 2-layer hypernetworks.
    """

    def __init__(self, n_agents: int, state_size: int, embed: int = 32, hypernet_layers: int = 2,
                 hypernet_embed: int = 64) -> None:
        super().__init__()
        self.n_agents, self.embed = n_agents, embed

        def hyper(out: int) -> nn.Module:
            if hypernet_layers == 1:
                return nn.Linear(state_size, out)
            return nn.Sequential(nn.Linear(state_size, hypernet_embed), nn.ReLU(), nn.Linear(hypernet_embed, out))

        self.hyper_w1 = hyper(n_agents * embed)
        self.hyper_w_final = hyper(embed)
        self.hyper_b1 = nn.Linear(state_size, embed)
        self.v = nn.Sequential(nn.Linear(state_size, embed), nn.ReLU(), nn.Linear(embed, 1))

    def forward(self, qs: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        """(..., n_agents) chosen Q values and (..., state) -> Q_tot (...)."""
        lead = qs.shape[:-1]
        q = qs.reshape(-1, 1, self.n_agents)
        s = states.reshape(-1, states.shape[-1])
        w1 = torch.abs(self.hyper_w1(s)).view(-1, self.n_agents, self.embed)
        b1 = self.hyper_b1(s).view(-1, 1, self.embed)
        hidden = F.elu(torch.bmm(q, w1) + b1)
        w_final = torch.abs(self.hyper_w_final(s)).view(-1, self.embed, 1)
        y = torch.bmm(hidden, w_final) + self.v(s).view(-1, 1, 1)
        return y.view(lead)


class VDNMixer(nn.Module):
    """Q_tot = sum of the agents' Q values."""

    def forward(self, qs: torch.Tensor, states: torch.Tensor | None = None) -> torch.Tensor:
        """(..., n_agents) -> (...)."""
        return qs.sum(dim=-1)


def masked_argmax(q: torch.Tensor, avail: torch.Tensor) -> torch.Tensor:
    """argmax over the last axis among available actions only (avail is 0/1 or bool)."""
    return q.masked_fill(avail == 0, float("-inf")).argmax(dim=-1)
