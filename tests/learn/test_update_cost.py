"""The update's shortcuts change no result beyond float noise: the site head scores only the rows where an
action other than NOOP is legal or was taken."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from pitfleet.env import EnvSpec
from pitfleet.learn import LearnConfig, Learner
from pitfleet.learn import learner as learner_module

CFG = LearnConfig(hidden=16, mixer_embed=8, hypernet_embed=16, site_head_width=8, window=16, burn_in=4)


SITES = ("L0", "L1", "D0")
K = 2  # routes per site: 1 + 3 x 2 = 7 actions


def named_spec() -> EnvSpec:
    """4 trucks, an observation holding every site feature the site head and the prior read, by name."""
    names = [f"{f}_{s}" for s in SITES for f in ("travel_time", "seen", "queue", "inbound", "busy", "wait")]
    names += ["prior_noop"] + [f"prior_{s}_route{r}" for s in SITES for r in range(K)]
    names += [f"own_{i}" for i in range(5)]
    return EnvSpec(n_agents=4, obs_size=len(names), state_size=9, n_actions=1 + len(SITES) * K, sites=SITES,
                   obs_features=tuple(names), k_routes=K)


def synthetic_batch(spec: EnvSpec) -> dict[str, np.ndarray]:
    """Windows where most trucks are not deciding (NOOP alone legal), as in a recorded shift, and one truck
    that took an action where NOOP alone was legal."""
    rng = np.random.default_rng(0)
    b, t, n, a = 6, 20, spec.n_agents, spec.n_actions
    deciding = rng.random((b, t + 1, n)) < 0.2
    avail = np.zeros((b, t + 1, n, a), dtype=np.int8)
    avail[..., 0] = 1
    avail[..., 1:] = deciding[..., None] & (rng.random((b, t + 1, n, a - 1)) < 0.7)
    choice = np.where(avail[:, :-1] > 0, rng.random((b, t, n, a)), -1.0).argmax(-1)
    i, j, k = np.argwhere(~deciding[:, 10:t])[0]
    choice[i, 10 + j, k] = 2  # not deciding, yet it took a dispatch action (inside the loss: after the burn-in)
    filled = np.ones((b, t), dtype=np.float32)
    filled[:, :4] = 0  # burn-in
    return {"obs": rng.uniform(-0.9, 0.9, (b, t + 1, n, spec.obs_size)).astype(np.float32),
            "state": rng.normal(size=(b, t + 1, spec.state_size)).astype(np.float32), "avail": avail,
            "actions": choice.astype(np.int64), "rewards": rng.normal(size=(b, t)).astype(np.float32),
            "terminated": np.zeros((b, t), np.float32), "filled": filled,
            "dt": rng.uniform(10, 60, (b, t)).astype(np.float32), "last0": np.full((b, n), -1, np.int64)}


@pytest.mark.parametrize("algo", ["qmix", "dqn", "prior"])
def test_site_head_on_the_deciding_rows_only_gives_the_loss_and_gradients_of_every_row(monkeypatch, algo):
    cfg = replace(CFG, prior="sptf", prior_margin=0.5) if algo == "prior" else replace(CFG, algo=algo)
    spec = named_spec()
    batch = synthetic_batch(spec)
    avail = torch.as_tensor(batch["avail"]).long()
    rows = learner_module.site_rows(avail, torch.as_tensor(batch["actions"]))
    assert 0.02 < rows.float().mean() < 0.6  # the shortcut skips most rows, and keeps some

    def loss_and_grads() -> tuple[torch.Tensor, list[torch.Tensor]]:
        torch.manual_seed(1)
        learner = Learner(cfg, spec, torch.device("cpu"))
        for p in learner.params:  # away from the zero-initialised output layers of a prior
            p.data.add_(0.05 * torch.randn_like(p))
        learner.target_agent.load_state_dict(learner.agent.state_dict())
        loss, _ = learner.loss(batch, env_steps=10)
        loss.backward()
        return loss.detach(), [p.grad.clone() for p in learner.params]

    fast, fast_grads = loss_and_grads()
    monkeypatch.setattr(learner_module, "site_rows", lambda avail, actions: torch.ones(avail.shape[:-1], dtype=bool))
    full, full_grads = loss_and_grads()
    assert torch.allclose(fast, full, rtol=1e-5, atol=1e-6), (fast, full)
    for a, b in zip(fast_grads, full_grads, strict=True):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6)
