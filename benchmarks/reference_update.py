"""A straightforward QMIX update in the PyMARL style, for comparison only (not used by pitfleet).

Per time step: build the inputs, run the whole agent network (fc1, GRU, fc2), and, after the loop, run the
mixer per time step and form one-step double-Q targets. Same networks and loss as ``pitfleet.learn.Learner``
with ``td_lambda = 0``.
"""

from __future__ import annotations

import torch

from pitfleet.learn.learner import Learner, build_inputs
from pitfleet.learn.networks import masked_argmax


def reference_loss(learner: Learner, batch: dict) -> torch.Tensor:
    cfg = learner.cfg
    obs = torch.as_tensor(batch["obs"])
    state = torch.as_tensor(batch["state"])
    avail = torch.as_tensor(batch["avail"]).long()
    actions = torch.as_tensor(batch["actions"])
    rewards = torch.as_tensor(batch["rewards"])
    terminated = torch.as_tensor(batch["terminated"])
    filled = torch.as_tensor(batch["filled"])
    b, t1, n, _ = obs.shape
    avail[..., 0] = torch.where(avail.sum(-1) == 0, torch.ones_like(avail[..., 0]), avail[..., 0])

    def unroll(net):
        h = net.initial_state(b * n)
        out = []
        for t in range(t1):
            last = actions[:, t - 1] if t > 0 else torch.full((b, n), -1, dtype=torch.long)
            inputs = build_inputs(cfg, obs[:, t], last, learner.n_actions).reshape(b * n, -1)
            q, h = net(inputs, h)
            out.append(q.view(b, n, -1))
        return torch.stack(out, dim=1)

    q = unroll(learner.agent)
    with torch.no_grad():
        tq = unroll(learner.target_agent)
    chosen_tot, next_tot = [], []
    for t in range(t1 - 1):
        chosen = q[:, t].gather(-1, actions[:, t].unsqueeze(-1)).squeeze(-1)
        chosen_tot.append(learner.mixer(chosen, state[:, t]))
        with torch.no_grad():
            best = masked_argmax(q[:, t + 1].detach(), avail[:, t + 1])
            nxt = tq[:, t + 1].gather(-1, best.unsqueeze(-1)).squeeze(-1)
            next_tot.append(learner.target_mixer(nxt, state[:, t + 1]))
    chosen_tot_t = torch.stack(chosen_tot, dim=1)
    targets = rewards + cfg.gamma * (1 - terminated) * torch.stack(next_tot, dim=1)
    td = (chosen_tot_t - targets.detach()) * filled
    return (td ** 2).sum() / filled.sum()


def reference_update(learner: Learner, batch: dict) -> float:
    loss = reference_loss(learner, batch)
    learner.optimizer.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(learner.params, learner.cfg.grad_clip)
    learner.optimizer.step()
    return float(loss)
