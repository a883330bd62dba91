"""The feed-forward agent network (``LearnConfig.agent = "mlp"``): its update matches a target computed by
hand, its Q at a step reads that step alone, the residual prior's step-0 identity holds, burn-in costs
nothing, and its checkpoints load as the right network (GRU checkpoints as before)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from pitfleet.cli.main import main
from pitfleet.env import MineDispatchEnv
from pitfleet.env.spec import EnvSpec
from pitfleet.errors import ConfigError
from pitfleet.experiments import resolve_policy
from pitfleet.learn import AgentNetwork, EpisodeBuffer, LearnConfig, LearnedPolicy, Learner, train
from pitfleet.learn.checkpoint import CheckpointError, load_checkpoint
from pitfleet.learn.config import saved_config
from pitfleet.learn.memory import estimate_training_memory
from pitfleet.learn.networks import FeedForwardAgent
from pitfleet.mine import preset

from .test_learn import policy_acts_as_its_network
from .test_prior import acts_as_dispatcher_over_a_shift, untrained_policy

SMALL = LearnConfig(agent="mlp", hidden=16, site_head_width=8, mixer_embed=8, hypernet_embed=16, seed=5,
                    prior="none", prior_margin=0.0)
PRIOR = replace(SMALL, prior="sptf")
SPEC = EnvSpec(n_agents=2, obs_size=3, state_size=4, n_actions=3, sites=())
"""a tiny env shape with no named features: no site head, no prior"""


def hand_batch() -> dict[str, np.ndarray]:
    """One episode of 3 steps for 2 trucks with 3 actions; truck 1 has one legal action at step 2."""
    rng = np.random.default_rng(0)
    avail = np.ones((1, 4, 2, 3), dtype=np.int8)
    avail[0, 2, 1] = [0, 1, 0]
    avail[0, 3, 0] = [1, 0, 1]
    return {"obs": rng.uniform(-1, 1, (1, 4, 2, 3)).astype(np.float32),
            "state": rng.uniform(-1, 1, (1, 4, 4)).astype(np.float32), "avail": avail,
            "actions": np.array([[[0, 2], [1, 1], [2, 0]]]), "rewards": np.array([[1.0, -0.5, 2.0]], np.float32),
            "terminated": np.zeros((1, 3), np.float32), "filled": np.ones((1, 3), np.float32),
            "dt": np.array([[30.0, 60.0, 90.0]], np.float32), "last0": np.array([[-1, 2]])}


def mlp_q(net: torch.nn.Module, obs: np.ndarray, last: int) -> np.ndarray:
    """Q of one truck at one step from the network's weights by hand: observation + last-action one-hot ->
    Linear -> ReLU -> Linear -> ReLU -> Linear."""
    x = torch.cat([torch.as_tensor(obs), F.one_hot(torch.tensor(max(last, 0)), 3).float() * (last >= 0)])
    sd = {k: v.detach() for k, v in net.state_dict().items()}
    h = torch.relu(sd["fc1.weight"] @ x + sd["fc1.bias"])
    h = torch.relu(sd["fc_mid.weight"] @ h + sd["fc_mid.bias"])
    return (sd["fc2.weight"] @ h + sd["fc2.bias"]).numpy().astype(np.float64)


@pytest.mark.parametrize(("algo", "lam", "terminal"), [("vdn", 0.0, True), ("vdn", 0.6, False),
                                                        ("dqn", 0.5, False), ("qmix", 0.8, True)])
def test_the_mlp_update_matches_a_hand_computed_target(algo, lam, terminal):
    """The loss is the mean squared difference between the taken Q (summed by VDN, mixed by QMIX, per truck
    for DQN) and the TD(lambda) target built by hand from the networks' own Q values (double Q: the online
    argmax among legal actions, the target network's value), the rewards and the semi-MDP discounts
    ``gamma ** (dt / 60)``; a truncated episode bootstraps at its end, a terminated one does not. One
    gradient step then moves the taken Q towards that target."""
    torch.manual_seed(1)
    cfg = replace(SMALL, algo=algo, td_lambda=lam, gamma=0.9, lr=1e-3, target_interval=1000)
    learner = Learner(cfg, SPEC, torch.device("cpu"))
    assert isinstance(learner.agent, FeedForwardAgent)
    with torch.no_grad():  # a target network unlike the online one, so double Q matters
        for p in learner.target_agent.parameters():
            p.add_(0.3 * torch.randn_like(p))
    batch = hand_batch()
    batch["terminated"][0, 2] = float(terminal)
    obs, actions, avail = batch["obs"][0], batch["actions"][0], batch["avail"][0]
    last = [batch["last0"][0], *actions]  # each truck's previous action at steps 0..3

    def taken_q() -> np.ndarray:
        return np.array([[mlp_q(learner.agent, obs[t, i], last[t][i])[actions[t, i]] for i in range(2)]
                         for t in range(3)])

    def mix(mixer: torch.nn.Module | None, qs: np.ndarray, t: int) -> float:
        if algo == "vdn":
            return float(qs.sum())
        assert mixer is not None
        with torch.no_grad():
            q = torch.as_tensor(qs, dtype=torch.float32)[None]
            return float(mixer(q, torch.as_tensor(batch["state"][0, t])[None]))

    chosen = taken_q()
    next_v = np.zeros((3, 2))  # V_{t+1} per truck: Q_target at the online network's legal argmax
    for t in range(3):
        for i in range(2):
            online = mlp_q(learner.agent, obs[t + 1, i], last[t + 1][i])
            best = int(np.argmax(np.where(avail[t + 1, i] > 0, online, -np.inf)))
            next_v[t, i] = mlp_q(learner.target_agent, obs[t + 1, i], last[t + 1][i])[best]
    rewards, discounts = batch["rewards"][0].astype(np.float64), 0.9 ** (batch["dt"][0] / 60.0)
    alive = 1.0 - batch["terminated"][0]

    def targets(v: np.ndarray) -> np.ndarray:
        y = np.zeros(3)
        y[2] = rewards[2] + discounts[2] * alive[2] * v[2]
        for t in (1, 0):
            y[t] = rewards[t] + discounts[t] * alive[t] * ((1 - lam) * v[t] + lam * y[t + 1])
        return y

    if algo == "dqn":
        y = np.stack([targets(next_v[:, i]) for i in range(2)], axis=1)  # (T, n): the team reward, per truck
        expected = float(((chosen - y) ** 2).mean())
    else:
        y = targets(np.array([mix(learner.target_mixer, next_v[t], t + 1) for t in range(3)]))
        chosen_tot = np.array([mix(learner.mixer, chosen[t], t) for t in range(3)])
        expected = float(((chosen_tot - y) ** 2).mean())
    with torch.no_grad():
        loss, _ = learner.loss(batch)
    assert float(loss) == pytest.approx(expected, rel=1e-5)

    learner.update(batch)
    after = taken_q()
    if algo == "dqn":
        before_err, after_err, moved = chosen - y, after - y, after - chosen
    else:
        totals = np.array([mix(learner.mixer, after[t], t) for t in range(3)])
        before_err, after_err, moved = chosen_tot - y, totals - y, totals - chosen_tot
    assert (after_err ** 2).sum() < (before_err ** 2).sum()  # closer to the target it was built from
    assert (moved * -before_err).sum() > 0


def test_an_mlp_step_reads_that_step_alone():
    """Shuffling the order of a sequence's steps shuffles the mlp's Q values the same way (the GRU's change:
    it reads the history), and stepping one step at a time equals unrolling, with an empty state."""
    torch.manual_seed(0)
    x = torch.randn(10, 3, 7)
    perm = torch.randperm(10)
    mlp, gru = FeedForwardAgent(7, 16, 5), AgentNetwork(7, 16, 5)
    with torch.no_grad():
        q = mlp.unroll(x, mlp.initial_state(3))
        torch.testing.assert_close(mlp.unroll(x[perm], mlp.initial_state(3)), q[perm])
        assert not torch.allclose(gru.unroll(x[perm], gru.initial_state(3)), gru.unroll(x, gru.initial_state(3))[perm])
        h = mlp.initial_state(3)
        assert h.shape == (3, 0)
        for t in range(10):
            q_t, h = mlp(x[t], h)
            torch.testing.assert_close(q_t, q[t])
            assert h.shape == (3, 0)
        _, _, features = mlp.unroll_parts(x, h)
        assert features.shape == (10, 3, 16)  # what the site head and the mixer's attention read


@pytest.mark.parametrize(("algo", "window"), [("qmix", 0.0), ("qmix_gmm", 30.0)])
def test_the_untrained_mlp_prior_policy_is_sptf(algo, window):
    """As for the GRU agent (tests/learn/test_prior.py): each deciding truck's greedy action is ``sptf``'s;
    with no decision window the shift is ``simulate`` under ``sptf``."""
    mine = preset("moderate", 7)
    policy = untrained_policy(replace(PRIOR, algo=algo), mine, window)
    assert isinstance(policy.agent, FeedForwardAgent)
    acts_as_dispatcher_over_a_shift(policy, mine, window)


@pytest.mark.parametrize("algo", ["qmix", "qmix_gmm"])
def test_the_mlp_policy_acts_as_its_training_network(algo):
    """LearnedPolicy.act (frozen network, numpy inputs) takes the actions of the unfrozen network stepped
    through ``build_inputs``, with the prior on and a correction that is not zero."""
    cfg = replace(PRIOR, algo=algo, mixer_attention=True)
    env = MineDispatchEnv(preset("moderate", 2), cfg.env_config(hours=0.5))
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    with torch.no_grad():
        learner.agent.fc2.weight.normal_(0.0, 0.5)
        assert learner.agent.site_head is not None
        learner.agent.site_head.out.weight.normal_(0.0, 0.5)
    policy = LearnedPolicy({"config": cfg.to_dict(), "learner": learner.state_dict(), "env_config": {},
                            "spec": env.spec.to_dict()}, "test")
    assert policy_acts_as_its_network(cfg, env, learner, policy) > 15
    batch = {k: v[None] for k, v in {"obs": np.zeros((3, env.n_agents, env.obs_size), np.float32),
                                     "state": np.zeros((3, env.state_size), np.float32),
                                     "avail": np.ones((3, env.n_agents, env.n_actions), np.int8),
                                     "actions": np.zeros((2, env.n_agents), np.int64),
                                     "rewards": np.ones(2, np.float32), "terminated": np.zeros(2, np.float32),
                                     "filled": np.ones(2, np.float32), "dt": np.full(2, 30.0, np.float32)}.items()}
    assert np.isfinite(learner.update(batch)["loss"])  # the mixer's attention reads the mlp's features


def test_burn_in_has_no_effect_or_cost_with_the_mlp():
    assert SMALL.burn_in == 16 and SMALL.burn_in_steps == 0 and replace(SMALL, agent="gru").burn_in_steps == 16
    sizes = (16, 133, 300, 16, 2000)
    assert (estimate_training_memory(SMALL, *sizes).updates
            == estimate_training_memory(replace(SMALL, burn_in=0), *sizes).updates
            < estimate_training_memory(replace(SMALL, agent="gru"), *sizes).updates)
    with pytest.raises(ConfigError, match="agent: must be one of gru, mlp"):
        LearnConfig(agent="lstm")
    assert LearnConfig().agent == "gru" and saved_config({}).agent == "gru"


def test_an_mlp_run_trains_without_burn_in_and_its_checkpoint_loads_as_an_mlp(tmp_path, monkeypatch):
    burn_ins: list[int] = []
    sample = EpisodeBuffer.sample

    def recording(self, batch, window=0, burn_in=0):
        burn_ins.append(burn_in)
        return sample(self, batch, window, burn_in)

    monkeypatch.setattr(EpisodeBuffer, "sample", recording)
    cfg = replace(PRIOR, steps=150, hours=0.2, n_envs=2, batch_size=4, updates_per_round=2, window=8, eval_every=150,
                  eval_seeds=(0,), eval_hours=0.2, buffer_mb=8)
    result = train(cfg, {1: preset("simple", 1)}, tmp_path / "run", train_sets=[1], progress=False,
                   log=lambda _: None)
    assert result.updates > 0 and burn_ins and set(burn_ins) == {0}
    best = tmp_path / "run" / "checkpoints" / "best.pt"
    assert load_checkpoint(best)["config"]["agent"] == "mlp"
    learned = resolve_policy(str(best)).learned  # ``pitfleet evaluate``'s loader
    assert learned is not None and isinstance(learned.agent, FeedForwardAgent)
    assert learned.run_episode(learned.make_env(preset("simple", 8), hours=0.2), 0).tons_delivered > 0
    # the same weights under a GRU config do not load: the config decides the network
    data = load_checkpoint(best)
    data["config"]["agent"] = "gru"
    with pytest.raises(CheckpointError, match="incomplete"):
        LearnedPolicy.from_checkpoint(data, str(best))


def test_a_gru_checkpoint_without_the_agent_field_loads_as_a_gru():
    env = MineDispatchEnv(preset("simple", 1), LearnConfig().env_config(hours=0.2))
    cfg = replace(SMALL, agent="gru")
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    old = {k: v for k, v in cfg.to_dict().items() if k != "agent"}  # written before the field existed
    policy = LearnedPolicy({"config": old, "learner": learner.state_dict(), "env_config": {},
                            "spec": env.spec.to_dict()}, "old")
    assert type(policy.agent) is AgentNetwork and policy.cfg.agent == "gru"


def test_a_bad_agent_in_a_train_config_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    Path("bad.toml").write_text('agent = "lstm"\n')
    try:
        code = main(["train", "--mine", "simple", "--config", "bad.toml", "--run-dir", "runs/x"])
    except SystemExit as exit_:
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "agent" in err and "gru, mlp" in err and not Path("runs/x").exists()
