"""``LearnConfig.action_head``: with ``shared`` an action's Q depends on its own features and the truck's state,
never on the action's index; ``per_action`` (the paper's head, old checkpoints) keeps one output per action."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from pitfleet.env import MineDispatchEnv
from pitfleet.errors import ConfigError
from pitfleet.learn import LearnConfig
from pitfleet.learn.config import config_from_dict, saved_config
from pitfleet.learn.learner import build_inputs, make_agent
from pitfleet.mine import preset

CFG = LearnConfig(hidden=16, site_head_width=8, seed=0)


def _env_and_obs():
    env = MineDispatchEnv(preset("moderate", 2), CFG.env_config(hours=0.5))
    env.reset(0)
    return env, env.get_obs_array()


def _twin_sites(env, obs: np.ndarray, a: str, b: str) -> np.ndarray:
    """A copy of ``obs`` in which site ``a`` is described exactly as site ``b`` (every feature named for it)."""
    names = {n: i for i, n in enumerate(env.spec.obs_features)}
    out = obs.copy()
    for name, i in names.items():
        if name.endswith(f"_{b}") or f"_{b}_route" in name:
            twin = name.replace(f"_{b}", f"_{a}")
            if twin in names:
                out[:, names[twin]] = obs[:, i]
    return out


def _scrambled(cfg: LearnConfig, env) -> torch.nn.Module:
    """The agent network of ``cfg`` with every weight drawn at random (nothing left at zero)."""
    agent = make_agent(cfg, env.spec)
    torch.manual_seed(3)
    with torch.no_grad():
        for p in agent.parameters():
            p.copy_(torch.randn_like(p))
    return agent.eval()


def _q(cfg: LearnConfig, agent, obs: np.ndarray, n_actions: int) -> np.ndarray:
    inputs = build_inputs(cfg, torch.as_tensor(obs), torch.full((obs.shape[0],), -1), n_actions)
    with torch.no_grad():
        q, _ = agent(inputs, agent.initial_state(obs.shape[0]))
    return q.numpy()


def test_the_shared_head_scores_two_sites_described_alike_the_same_whatever_their_index():
    env, obs = _env_and_obs()
    sites, k = env.spec.sites, env.spec.k_routes
    a, b = sites[0], sites[1]
    twins = _twin_sites(env, obs, a, b)
    actions = {s: [1 + sites.index(s) * k + r for r in range(k)] for s in (a, b)}
    shared = _scrambled(CFG, env)
    q = _q(CFG, shared, obs, env.n_actions)  # as the sites are, their values differ
    assert np.abs(q[:, actions[a]] - q[:, actions[b]]).max() > 1e-2
    q = _q(CFG, shared, twins, env.n_actions)
    np.testing.assert_allclose(q[:, actions[a]], q[:, actions[b]], rtol=1e-5, atol=1e-5)
    assert shared.fc2.out_features == 1
    # the paper's head has an output per action: the same two sites get different values
    per_action_cfg = replace(CFG, action_head="per_action")
    q = _q(per_action_cfg, _scrambled(per_action_cfg, env), twins, env.n_actions)
    assert np.abs(q[:, actions[a]] - q[:, actions[b]]).max() > 1e-2


def test_the_shared_head_changes_no_choice_of_the_untrained_prior():
    """The shared head's per-truck value is added to every action alike, and starts at zero with a prior."""
    env, obs = _env_and_obs()
    agent = make_agent(CFG, env.spec).eval()
    inputs = build_inputs(CFG, torch.as_tensor(obs), torch.full((obs.shape[0],), -1), env.n_actions)
    with torch.no_grad():
        q, _ = agent(inputs, agent.initial_state(obs.shape[0]))
        np.testing.assert_array_equal(q.numpy(), agent.prior(inputs[:, :agent.obs_size]).numpy())


def test_old_configs_keep_the_per_action_head_and_a_wrong_name_is_one_line():
    assert LearnConfig().action_head == "shared"
    assert saved_config({"algo": "qmix"}).action_head == "per_action"  # a checkpoint from before the field
    assert saved_config({"algo": "qmix", "action_head": "shared"}).action_head == "shared"
    with pytest.raises(ConfigError, match=r"action_head.*one of shared, per_action"):
        config_from_dict({"action_head": "per_site"})


@pytest.mark.parametrize(("site_head", "expected"), [
    (True, "network: gru, site head on, action head shared"),
    (False, "network: gru, site head off, action head per_action (action_head = shared needs the site head: "
            "site_head = false turns it off)"),
])
def test_a_run_says_which_action_head_it_trains(tmp_path, site_head, expected):
    from pitfleet.learn import train

    cfg = LearnConfig(steps=20, hours=0.3, n_envs=1, batch_size=4, updates_per_round=1, hidden=16, mixer_embed=8,
                      hypernet_embed=16, eval_every=10**6, eval_seeds=(0,), eval_hours=0.3, buffer_mb=8,
                      prior="none", prior_margin=0.0, site_head=site_head, site_head_width=8)
    lines: list[str] = []
    train(cfg, {1: preset("simple", 1)}, tmp_path / "r", train_sets=[1], eval_mines={7: preset("simple", 7)},
          progress=False, log=lines.append)
    assert any(line.startswith(expected) for line in lines), lines
