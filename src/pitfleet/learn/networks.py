"""Agent networks shared by all trucks (recurrent or feed-forward), and the mixers: QMIX (hypernetworks,
monotone) and VDN (sum)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn
from torch.nn import functional as F

from pitfleet.env.spec import EnvSpec
from pitfleet.learn.config import LearnConfig

SITE_FEATURES = ("travel_time", "seen", "queue", "inbound", "busy", "wait", "suggest")
"""per-site observation features (``{name}_{site}``) the site head reads for each dispatch action"""


class SiteHead(nn.Module):
    """A Q term per dispatch action from that action's own features, by one small MLP shared by every site.

    Action ``(site s, route r)`` is described by site s's observation features (travel time, queue, inbound,
    busy share, expected wait, whether it is seen) and a one-hot of r; its term is
    ``w . relu(A h + B x_{s,r} + c)``. The same weights score every site, so what is learnt about one shovel's
    queue carries over to the others and to mines whose sites sit elsewhere; the plain linear head alone has
    to learn it for each output separately. NOOP gets 0.

    Args:
        hidden: width of the agent network's recurrent state ``h``.
        index: (actions - 1, F) observation indices of each non-NOOP action's features.
        extra: (actions - 1, E) constant features of each action (the route one-hot).
        width: hidden width of the MLP.
    """

    index: torch.Tensor
    extra: torch.Tensor

    def __init__(self, hidden: int, index: torch.Tensor, extra: torch.Tensor, width: int = 32) -> None:
        super().__init__()
        self.register_buffer("index", index.long())
        self.register_buffer("extra", extra.float())
        self.h_proj = nn.Linear(hidden, width)
        self.x_proj = nn.Linear(index.shape[1] + extra.shape[1], width, bias=False)
        self.out = nn.Linear(width, 1, bias=False)
        self._fused: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    def freeze(self, obs_size: int) -> None:
        """For a deployed policy whose weights no longer change: precompute the constant part of every
        action's pre-activation (route one-hot and bias) and the transposed weights, so a decision costs
        fewer kernels. Call again after changing weights; ``thaw`` undoes it."""
        self._fused = self._fused_weights(obs_size)

    def thaw(self) -> None:
        """Back to computing from the weights at every call."""
        self._fused = None

    @torch.no_grad()
    def _fused_weights(self, obs_size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        n_feat = self.index.shape[1]
        w_x, w_e = self.x_proj.weight[:, :n_feat], self.x_proj.weight[:, n_feat:]
        const = self.extra.to(w_e.dtype) @ w_e.t() + self.h_proj.bias
        return w_x.t().contiguous(), const, self.h_proj.weight.t().contiguous()

    def forward(self, h: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """(..., hidden) and observations (..., obs) -> (..., actions) Q terms (0 for NOOP)."""
        return F.pad(self.action_terms(h, obs), (1, 0))

    def action_terms(self, h: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """(..., hidden) and observations (..., obs) -> (..., actions - 1) Q terms of the non-NOOP actions."""
        if self._fused is not None and h.dim() == 2 and not torch.is_grad_enabled():  # a frozen, deployed policy
            w_x, const, w_h = self._fused
            n_actions, n_feat = self.index.shape
            n = h.shape[0]
            # 2-D matrix products only: a batched 3-D matmul costs several times more per call at this size
            x = obs.index_select(-1, self.index.reshape(-1)).view(n * n_actions, n_feat)
            z = torch.mm(x, w_x).view(n, n_actions, -1).add_(const).add_(torch.mm(h, w_h).unsqueeze(1)).relu_()
            return torch.mv(z.view(n * n_actions, -1), self.out.weight[0]).view(n, n_actions)
        x = obs[..., self.index]  # (..., A-1, F)
        x = torch.cat([x, self.extra.to(x.dtype).expand(*x.shape[:-1], self.extra.shape[1])], dim=-1)
        # In place on the one (..., A-1, width) tensor, the largest of an update (50 MB at 10 trucks): the same
        # sums as relu(h_proj(h) + x_proj(x)) without two more tensors of its size (a linear layer's backward
        # needs its input, not its output; relu's needs only its result).
        z = self.x_proj(x).add_(self.h_proj(h).unsqueeze(-2)).relu_()
        return self.out(z).squeeze(-1)


PRIOR_MAX_COST = 1e6
"""decoded heuristic costs are capped here (in ``prior_scale_s`` units): an impossible action gets a very low
but finite Q, so no infinity reaches a loss"""


class ResidualPrior(nn.Module):
    """The heuristic's Q of every action, ``-beta * cost``, from the env's prior features (``prior_*``).

    A feature ``f`` holds a cost ``c`` as ``(c - 1) / (c + 1)`` (``pitfleet.env.observe.encode_prior_cost``);
    the prior decodes it, ``c = 2 / (1 - f) - 1``, capped at ``PRIOR_MAX_COST``. No weights: the agent
    network's own Q is the learned correction added to it.

    Args:
        index: (actions,) observation index of each action's cost feature (NOOP first).
        beta: Q units per unit of cost.
    """

    index: torch.Tensor

    def __init__(self, index: torch.Tensor, beta: float) -> None:
        super().__init__()
        self.register_buffer("index", index.long())
        self.beta = float(beta)
        self.min_gap = 2.0 / (1.0 + PRIOR_MAX_COST)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Observations (..., obs) -> (..., actions) prior Q values."""
        f = obs.index_select(-1, self.index)
        return (2.0 / (1.0 - f).clamp(min=self.min_gap) - 1.0) * -self.beta


class SuggestionPrior(ResidualPrior):
    """A dispatcher's choices as a prior: ``beta`` for the action it suggests, 0 for every other, and
    ``beta`` for NOOP (action 0) where it suggests nothing, from the env's one-hot ``suggest_*`` features
    (1 for the suggested action, -1 for the others).

    Args:
        index: (actions - 1,) observation index of each non-NOOP action's suggestion feature.
        beta: the suggested action's Q above the others'.
    """

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Observations (..., obs) -> (..., actions) prior Q values."""
        s = (obs.index_select(-1, self.index) + 1.0) * 0.5
        none = 1.0 - s.sum(-1, keepdim=True).clamp(max=1.0)
        return torch.cat([none, s], dim=-1) * self.beta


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
        site_head: a ``SiteHead`` whose per-action terms are added to the linear head (it reads the raw
            observation, the first ``obs_size`` inputs); None for the linear head alone.
        obs_size: length of the observation part of the input (needed with a site head or a prior).
        prior: a ``ResidualPrior`` whose Q is added to the network's (residual Q): the network's output layers
            (the linear head and the site head's last layer) then start at zero, so the untrained network's Q
            is the prior's. None: the network's Q alone.
        shared_head: with a site head, the linear head is one value per truck added to every action
            (``LearnConfig.action_head = "shared"``), so every action-dependent term comes from the site head,
            whose weights are the same for every site: nothing the network learns is tied to a site's index.
            False (or no site head): one linear output per action (``"per_action"``), which can learn a site's
            index on the training mines, wherever that site sits on another.
    """

    def __init__(self, input_size: int, hidden: int, n_actions: int, encoder: nn.Module | None = None,
                 site_head: SiteHead | None = None, obs_size: int = 0, prior: ResidualPrior | None = None,
                 shared_head: bool = False) -> None:
        super().__init__()
        self.hidden = hidden
        self.n_actions = n_actions
        self.shared_head = bool(shared_head and site_head is not None)
        self.encoder = encoder
        self.site_head = site_head
        self.obs_size = obs_size
        self.prior = prior
        self.fc1 = nn.Linear(int(getattr(encoder, "out_size")) if encoder is not None else input_size, hidden)  # noqa: B009
        self.rnn = nn.GRU(hidden, hidden)
        self.fc2 = nn.Linear(hidden, 1 if self.shared_head else n_actions)
        if prior is not None:  # the correction starts at zero: the untrained policy is the heuristic
            nn.init.zeros_(self.fc2.weight)
            nn.init.zeros_(self.fc2.bias)
            if site_head is not None:
                nn.init.zeros_(site_head.out.weight)
        self._first_layer: Callable[[torch.Tensor], torch.Tensor] | None = None

    def freeze(self) -> None:
        """For a deployed policy whose weights no longer change: precompute what the site head and the
        encoder allow (fewer kernels per decision; used only without autograd). Call again after changing
        weights; ``thaw`` undoes it."""
        if self.site_head is not None:
            self.site_head.freeze(self.obs_size)
        fuse = getattr(self.encoder, "fuse_first_layer", None)
        self._first_layer = fuse(self.fc1) if fuse is not None else None

    def thaw(self) -> None:
        """Back to computing from the weights at every call."""
        if self.site_head is not None:
            self.site_head.thaw()
        self._first_layer = None

    def initial_state(self, batch: int, device: torch.device | str = "cpu") -> torch.Tensor:
        """Zero GRU state for ``batch`` trucks."""
        return torch.zeros(batch, self.hidden, device=device)

    def forward(self, inputs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step: (batch, input) and (batch, hidden) -> (Q (batch, actions), new hidden)."""
        if self._first_layer is not None and inputs.dim() == 2 and not torch.is_grad_enabled():
            z = self._first_layer(inputs)  # a frozen, deployed policy: the fused encoder and first layer
        else:
            z = self.fc1(self.encoder(inputs) if self.encoder is not None else inputs)
        # One step of the GRU as the cell kernel: the same weights and arithmetic as ``self.rnn`` (the test
        # checks) at half its per-call cost, which is a fifth of a fleet decision at 10 trucks.
        w_ih, w_hh, b_ih, b_hh = self.rnn.all_weights[0]
        h_new = torch.gru_cell(F.relu(z), h, w_ih, w_hh, b_ih, b_hh)
        q = self._linear(h_new)
        if self.site_head is not None:
            q[..., 1:] += self.site_head.action_terms(h_new, inputs[..., :self.obs_size])
        if self.prior is not None:
            q += self.prior(inputs[..., :self.obs_size])
        return q, h_new

    def _linear(self, h: torch.Tensor) -> torch.Tensor:
        """The linear head's (..., actions) terms: one per action, or with ``shared_head`` the truck's one value
        in every column (a new tensor either way, so the site head may add to it in place)."""
        q = self.fc2(h)
        return q.expand(*q.shape[:-1], self.n_actions).contiguous() if self.shared_head else q

    def unroll(self, inputs: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """Whole sequences: (time, batch, input) -> Q (time, batch, actions)."""
        return self.unroll_with_states(inputs, h)[0]

    def unroll_with_states(self, inputs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Whole sequences: Q (time, batch, actions) and the GRU outputs (time, batch, hidden) that made them."""
        correction, prior, out = self.unroll_parts(inputs, h)
        return (correction if prior is None else correction + prior), out

    def unroll_parts(self, inputs: torch.Tensor, h: torch.Tensor, site_rows: torch.Tensor | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """Whole sequences: the network's own Q (the correction, with a prior), the prior's Q (None without
        one), each (time, batch, actions), and the GRU outputs (time, batch, hidden).

        ``site_rows`` (time, batch) bool: the rows the site head scores (None: all). The others get no site
        term, which only their NOOP is free of: give every row where an action other than NOOP is legal or was
        taken. An update's other rows (a truck that is not deciding, padding: about 87% at 10 trucks) never
        need one, and the site head is the largest part of an update.
        """
        x = self.encoder(inputs) if self.encoder is not None else inputs
        out, _ = self.rnn(F.relu(self.fc1(x)), h.unsqueeze(0))
        return self._heads(out, inputs, site_rows)

    def _heads(self, out: torch.Tensor, inputs: torch.Tensor, site_rows: torch.Tensor | None
               ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """The output heads over whole sequences of hidden features ``out`` (time, batch, hidden): the linear
        head plus the site head (on ``site_rows`` only, see ``unroll_parts``), the prior, and ``out``."""
        q = self._linear(out)
        if self.site_head is not None and site_rows is None:
            q = q + self.site_head(out, inputs[..., :self.obs_size])
        elif self.site_head is not None and site_rows is not None:
            rows = site_rows.reshape(-1).nonzero().squeeze(-1)
            picked = inputs.reshape(-1, inputs.shape[-1]).index_select(0, rows)[:, :self.obs_size]
            terms = self.site_head(out.reshape(-1, out.shape[-1]).index_select(0, rows), picked)
            q = q.reshape(-1, q.shape[-1]).index_add(0, rows, terms).view(q.shape)
        prior = self.prior(inputs[..., :self.obs_size]) if self.prior is not None else None
        return q, prior, out


class FeedForwardAgent(AgentNetwork):
    """Linear -> ReLU -> Linear -> ReLU -> Linear (``LearnConfig.agent = "mlp"``): the GRU agent's inputs and
    output heads (the site head and the residual prior included), with the GRU cell replaced by a Linear + ReLU
    layer, so a step's Q values depend on that step's input alone (the observation and the last action).

    With full observation the env's state is nearly Markov, and without recurrence the updates need no burn-in
    (``LearnConfig.burn_in_steps`` is 0) and may use short windows. The step API stays the GRU agent's, so the
    runner, the policy and the env adapters work unchanged: the state is an empty ``(batch, 0)`` tensor,
    passed in and returned as it is. The hidden features (the second layer's output, width ``hidden``) are
    what ``unroll_parts`` returns as the states: the site head and the mixer's attention read them as they read
    the GRU's outputs.

    Args: those of ``AgentNetwork``.
    """

    def __init__(self, input_size: int, hidden: int, n_actions: int, encoder: nn.Module | None = None,
                 site_head: SiteHead | None = None, obs_size: int = 0, prior: ResidualPrior | None = None,
                 shared_head: bool = False) -> None:
        super().__init__(input_size, hidden, n_actions, encoder, site_head, obs_size, prior, shared_head)
        del self.rnn
        self.fc_mid = nn.Linear(hidden, hidden)

    def initial_state(self, batch: int, device: torch.device | str = "cpu") -> torch.Tensor:
        """An empty state (batch, 0): the network has none."""
        return torch.zeros(batch, 0, device=device)

    def forward(self, inputs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step: (batch, input) and the (ignored) state -> (Q (batch, actions), the same state)."""
        if self._first_layer is not None and inputs.dim() == 2 and not torch.is_grad_enabled():
            z = self._first_layer(inputs)  # a frozen, deployed policy: the fused encoder and first layer
        else:
            z = self.fc1(self.encoder(inputs) if self.encoder is not None else inputs)
        features = F.relu(self.fc_mid(F.relu(z)))
        q = self._linear(features)
        if self.site_head is not None:
            q[..., 1:] += self.site_head.action_terms(features, inputs[..., :self.obs_size])
        if self.prior is not None:
            q += self.prior(inputs[..., :self.obs_size])
        return q, h

    def unroll_parts(self, inputs: torch.Tensor, h: torch.Tensor, site_rows: torch.Tensor | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """Whole sequences (time, batch, input), every step on its own: the correction, the prior's Q (None
        without one), each (time, batch, actions), and the hidden features (time, batch, hidden);
        ``site_rows`` as for the GRU agent."""
        x = self.encoder(inputs) if self.encoder is not None else inputs
        return self._heads(F.relu(self.fc_mid(F.relu(self.fc1(x)))), inputs, site_rows)


class QMixer(nn.Module):
    """Monotonic mixing network: Q_tot = w_final . ELU(W1 q + b1) + V(s), with W1, w_final = |hypernet(s)|.

    Args:
        spec: the env's shape: its trucks (``n_agents``) and global state length (``state_size``).
        cfg: the run's settings: the mixing width (``mixer_embed``), 1 (linear) or 2 (Linear -> ReLU ->
            Linear) hypernetworks (``hypernet_layers``) of hidden width ``hypernet_embed``, and, with
            ``mixer_attention``, multi-head self-attention (``attention_heads`` heads of width
            ``attention_dim``) over the trucks' embeddings (their agent networks' hidden outputs, the GRU's or
            the feed-forward agent's last hidden layer, of width ``hidden``), mean-pooled and fed to the
            hypernetworks beside the state. It lives in the mixer, which only training uses, so acting stays
            decentralised.
    """

    def __init__(self, spec: EnvSpec, cfg: LearnConfig) -> None:
        super().__init__()
        n_agents, state_size = spec.n_agents, spec.state_size
        embed, hypernet_layers, hypernet_embed = cfg.mixer_embed, cfg.hypernet_layers, cfg.hypernet_embed
        self.n_agents, self.embed = n_agents, embed
        self.attention: nn.MultiheadAttention | None = None
        if cfg.mixer_attention and cfg.attention_heads:
            self.attn_in = nn.Linear(cfg.hidden, cfg.attention_dim)
            self.attention = nn.MultiheadAttention(cfg.attention_dim, cfg.attention_heads, batch_first=True)
            state_size = state_size + cfg.attention_dim

        def hyper(out: int) -> nn.Module:
            if hypernet_layers == 1:
                return nn.Linear(state_size, out)
            return nn.Sequential(nn.Linear(state_size, hypernet_embed), nn.ReLU(), nn.Linear(hypernet_embed, out))

        self.hyper_w1 = hyper(n_agents * embed)
        self.hyper_w_final = hyper(embed)
        self.hyper_b1 = nn.Linear(state_size, embed)
        self.v = nn.Sequential(nn.Linear(state_size, embed), nn.ReLU(), nn.Linear(embed, 1))

    def forward(self, qs: torch.Tensor, states: torch.Tensor, agent_embeds: torch.Tensor | None = None) -> torch.Tensor:
        """(..., n_agents) chosen Q values, (..., state) and, with attention, (..., n_agents, agent_embed)
        embeddings -> Q_tot (...)."""
        lead = qs.shape[:-1]
        q = qs.reshape(-1, 1, self.n_agents)
        s = states.reshape(-1, states.shape[-1])
        if self.attention is not None:
            if agent_embeds is None:
                raise ValueError("this mixer attends over the trucks' embeddings; pass agent_embeds")
            e = self.attn_in(agent_embeds.reshape(-1, self.n_agents, agent_embeds.shape[-1]))
            context, _ = self.attention(e, e, e, need_weights=False)
            s = torch.cat([s, context.mean(dim=1)], dim=-1)
        w1 = torch.abs(self.hyper_w1(s)).view(-1, self.n_agents, self.embed)
        b1 = self.hyper_b1(s).view(-1, 1, self.embed)
        hidden = F.elu(torch.bmm(q, w1) + b1)
        w_final = torch.abs(self.hyper_w_final(s)).view(-1, self.embed, 1)
        y = torch.bmm(hidden, w_final) + self.v(s).view(-1, 1, 1)
        return y.view(lead)


class VDNMixer(nn.Module):
    """Q_tot = sum of the agents' Q values."""

    def forward(self, qs: torch.Tensor, states: torch.Tensor | None = None,
                agent_embeds: torch.Tensor | None = None) -> torch.Tensor:
        """(..., n_agents) -> (...)."""
        return qs.sum(dim=-1)


def masked_argmax(q: torch.Tensor, avail: torch.Tensor) -> torch.Tensor:
    """argmax over the last axis among available actions only (avail is 0/1 or bool)."""
    return q.masked_fill(avail == 0, float("-inf")).argmax(dim=-1)
