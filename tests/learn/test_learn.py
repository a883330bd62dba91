"""Learners: mixer monotonicity, targets by hand, masks, padding, replay, tiny runs, determinism, resume."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from pitfleet.env import EnvSpec
from pitfleet.errors import ConfigError
from pitfleet.learn import (
    Episode,
    EpisodeBuffer,
    LearnConfig,
    LearnedPolicy,
    Learner,
    QMixer,
    config_from_dict,
    load_config,
    masked_argmax,
    select_actions,
    td_lambda_targets,
    train,
)
from pitfleet.learn.checkpoint import CheckpointError, load_checkpoint
from pitfleet.mine import preset

SIZES_3456 = EnvSpec(n_agents=3, obs_size=4, state_size=5, n_actions=6, sites=())
"""3 trucks, observations of 4, a state of 5, 6 actions (the fake episodes' sizes)"""
TINY = LearnConfig(steps=400, hours=0.3, n_envs=2, batch_size=4, updates_per_round=2, hidden=16, mixer_embed=8,
                   hypernet_embed=16, eval_every=200, eval_seeds=(0,), eval_hours=0.3, eps_anneal_steps=300,
                   buffer_mb=8, target_interval=2, prior="none", prior_margin=0.0, eps_start=1.0)
"""the plain networks (the ``paper`` recipe's prior and epsilon): these tests pin their mechanics"""


@pytest.mark.parametrize(("layers", "heads"), [(1, 0), (2, 0), (1, 2)])
def test_qmix_is_monotone_in_every_agent_q(layers, heads):
    torch.manual_seed(0)
    mixer = QMixer(EnvSpec(n_agents=5, obs_size=1, state_size=7, n_actions=1, sites=()),
                   LearnConfig(mixer_embed=8, hypernet_layers=layers, hypernet_embed=16, mixer_attention=heads > 0,
                               attention_heads=max(heads, 1), hidden=6, attention_dim=8))
    for _ in range(20):
        qs = (torch.randn(64, 5) * 10).requires_grad_(True)
        states = torch.randn(64, 7) * 3
        embeds = torch.randn(64, 5, 6) if heads else None
        mixer(qs, states, embeds).sum().backward()
        assert (qs.grad >= 0).all()
    if heads:  # the attention really feeds the mixing: other embeddings, other Q_tot
        qs, states = torch.randn(8, 5), torch.randn(8, 7)
        assert not torch.allclose(mixer(qs, states, torch.randn(8, 5, 6)), mixer(qs, states, torch.randn(8, 5, 6)))


def test_td_targets_by_hand():
    r = torch.tensor([[1.0, 2.0, 3.0]])
    v = torch.tensor([[10.0, 20.0, 30.0]])
    g = torch.full((1, 3), 0.5)
    zero, one = torch.zeros(1, 3), torch.ones(1, 3)
    assert td_lambda_targets(r, zero, one, v, g, 0.0).tolist() == [[6.0, 12.0, 18.0]]
    assert td_lambda_targets(r, torch.tensor([[0.0, 0.0, 1.0]]), one, v, g, 0.0).tolist() == [[6.0, 12.0, 3.0]]
    assert td_lambda_targets(r, zero, one, v, g, 1.0).tolist() == [[6.5, 11.0, 18.0]]
    # lambda = 0.5: y2 = 18, y1 = 2 + .5 (.5 * 20 + .5 * 18) = 11.5, y0 = 1 + .5 (.5 * 10 + .5 * 11.5) = 6.375
    assert td_lambda_targets(r, zero, one, v, g, 0.5).tolist() == [[6.375, 11.5, 18.0]]
    # padding: the last real step bootstraps on its own next value and the padded step is 0
    assert td_lambda_targets(r, zero, torch.tensor([[1.0, 1.0, 0.0]]), v, g, 1.0).tolist() == [[7.0, 12.0, 0.0]]


def test_masked_choices_never_pick_unavailable_actions():
    rng = np.random.default_rng(0)
    avail = (rng.random((200, 5, 9)) < 0.3).astype(np.int8)
    avail[..., 0] = 1
    q = rng.normal(size=avail.shape) * 100
    for eps in (0.0, 0.5, 1.0):
        actions = select_actions(q, avail, eps, rng)
        assert np.take_along_axis(avail, actions[..., None], -1).all()
    greedy = masked_argmax(torch.as_tensor(q), torch.as_tensor(avail)).numpy()
    assert np.take_along_axis(avail, greedy[..., None], -1).all()
    # with epsilon 1 every legal action of a row turns up
    row = np.zeros((5000, 1, 4), dtype=np.int8)
    row[..., [0, 2, 3]] = 1
    picks = select_actions(np.zeros((5000, 1, 4)), row, 1.0, rng)
    assert set(np.unique(picks)) == {0, 2, 3}


def fake_episode(steps, n=3, obs=4, state=5, actions=6, seed=0):
    rng = np.random.default_rng(seed)
    avail = np.ones((steps + 1, n, actions), dtype=np.int8)
    return Episode(obs=rng.normal(size=(steps + 1, n, obs)).astype(np.float32),
                   state=rng.normal(size=(steps + 1, state)).astype(np.float32), avail=avail,
                   actions=rng.integers(0, actions, size=(steps, n)), rewards=rng.normal(size=steps).astype(np.float32),
                   terminated=np.eye(1, steps, steps - 1, dtype=np.float32)[0], dt=np.full(steps, 30.0, np.float32))


def test_buffer_wraps_around_and_pads():
    buffer = EpisodeBuffer(0.003, 10, 3, 4, 5, 6, np.random.default_rng(0))  # room for 2 episodes
    assert buffer.capacity == 2
    for i, steps in enumerate((4, 7, 5)):
        buffer.insert(fake_episode(steps, seed=i))
    assert buffer.size == 2 and buffer.next == 1
    assert sorted(buffer.lengths.tolist()) == [5, 7]  # the first episode (4 steps) was overwritten
    batch = buffer.sample(2)
    assert batch["rewards"].shape == (2, 7) and batch["obs"].shape == (2, 8, 3, 4)
    assert sorted(batch["filled"].sum(axis=1).tolist()) == [5.0, 7.0]


def test_padding_never_enters_the_loss():
    cfg = replace(TINY, hidden=8)
    for algo in ("qmix", "vdn", "dqn"):
        torch.manual_seed(0)
        learner = Learner(replace(cfg, algo=algo), SIZES_3456, torch.device("cpu"))
        buffer = EpisodeBuffer(1, 10, 3, 4, 5, 6, np.random.default_rng(0))
        buffer.insert(fake_episode(4, seed=1))
        buffer.insert(fake_episode(9, seed=2))
        batch = buffer.sample(2)
        short = int(np.argmin(batch["filled"].sum(axis=1)))
        loss, _ = learner.loss(batch)
        garbage = {k: v.copy() for k, v in batch.items()}
        garbage["rewards"][short, 4:] = 1e6
        garbage["obs"][short, 6:] = 1e3
        garbage["state"][short, 6:] = -1e3
        garbage["actions"][short, 5:] = 5
        loss2, _ = learner.loss(garbage)
        assert torch.isclose(loss, loss2), algo


@pytest.fixture(scope="module")
def simple_mines():
    return {1: preset("simple", 1), 2: preset("simple", 2)}, {7: preset("simple", 7)}


@pytest.mark.parametrize("algo", ["qmix", "vdn", "dqn", "qmix+attention"])
def test_tiny_training_run_writes_logs_and_checkpoints(tmp_path, simple_mines, algo):
    mines, evals = simple_mines
    cfg = replace(TINY, algo="qmix", mixer_attention=True) if algo == "qmix+attention" else replace(TINY, algo=algo)
    result = train(cfg, mines, tmp_path / algo, train_sets=[1, 2], eval_mines=evals,
                   progress=False, log=lambda _: None)
    assert result.steps >= 400 and result.updates > 0 and np.isfinite(result.losses).all()
    run = tmp_path / algo
    assert (run / "config.toml").is_file() and (run / "checkpoints" / "last.pt").is_file()
    assert (run / "checkpoints" / "best.pt").is_file()
    assert load_config(run / "config.toml") == cfg  # the run folder's config is the run's, every field
    last = load_checkpoint(run / "checkpoints" / "last.pt")
    assert last["config"] == cfg.to_dict() and last["steps"] == result.steps and "buffer" in last
    assert "buffer" not in load_checkpoint(run / "checkpoints" / "best.pt")  # networks only
    lines = (run / "metrics.csv").read_text().splitlines()
    assert lines[0].startswith("step,") and len(lines) > 2
    policy = LearnedPolicy.load(run / "checkpoints" / "best.pt")
    env = policy.make_env(preset("simple", 9), hours=0.3)
    assert policy.run_episode(env, 0).tons_delivered >= 0


def test_same_seed_same_losses_and_resume_continues_identically(tmp_path, simple_mines):
    mines, evals = simple_mines
    cfg = replace(TINY, eval_every=1)  # a checkpoint every round
    quiet = {"progress": False, "log": lambda _: None, "train_sets": [1, 2], "eval_mines": evals}
    a = train(cfg, mines, tmp_path / "a", **quiet)
    b = train(cfg, mines, tmp_path / "b", **quiet)
    assert a.losses == b.losses and a.steps == b.steps
    train(cfg, mines, tmp_path / "c", stop_after_rounds=2, **quiet)  # "interrupted" after round 2
    c = train(cfg, mines, tmp_path / "c", resume=True, **quiet)
    assert c.losses == a.losses and c.steps == a.steps
    rows = [(tmp_path / run / "metrics.csv").read_text().count("\n") for run in ("a", "c")]
    assert rows[0] == rows[1]  # rows logged after the checkpoint were dropped and redone
    # every metrics column but the wall clock, and the networks, random streams and replay of last.pt
    metrics = {run: metrics_without_wall(tmp_path / run / "metrics.csv") for run in ("a", "b", "c")}
    assert metrics["a"] == metrics["b"] == metrics["c"] and len(metrics["a"]) >= 2
    lasts = [load_checkpoint(tmp_path / run / "checkpoints" / "last.pt") for run in ("a", "c")]
    assert_same_checkpoint(lasts[0], lasts[1])


def metrics_without_wall(path):
    import csv

    with path.open(newline="") as f:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]


def assert_same_checkpoint(a, b, where="checkpoint"):
    """Equal values everywhere but the wall clock (``wall_s``)."""
    if isinstance(a, dict):
        assert set(a) == set(b), where
        for key in a:
            if key != "wall_s":
                assert_same_checkpoint(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same_checkpoint(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    else:
        assert a == b or (a != a and b != b), where  # NaN (no evaluation yet) equals NaN


def test_a_run_is_never_overwritten_without_resume_or_force(tmp_path, simple_mines):
    mines, evals = simple_mines
    quiet = {"progress": False, "log": lambda _: None, "train_sets": [1], "eval_mines": evals}
    train(replace(TINY, steps=100), mines, tmp_path / "r", **quiet)
    with pytest.raises(ConfigError, match="already holds a run"):
        train(replace(TINY, steps=100), mines, tmp_path / "r", **quiet)
    train(replace(TINY, steps=100), mines, tmp_path / "r", force=True, **quiet)
    with pytest.raises(ConfigError, match=r"no checkpoints/last\.pt"):
        train(TINY, mines, tmp_path / "empty", resume=True, **quiet)


def test_one_policy_dispatches_a_fleet_of_another_size(tmp_path, simple_mines):
    mines, evals = simple_mines
    quiet = {"progress": False, "log": lambda _: None, "train_sets": [1], "eval_mines": evals}
    train(replace(TINY, steps=100), mines, tmp_path / "r", **quiet)
    policy = LearnedPolicy.load(tmp_path / "r" / "checkpoints" / "best.pt")
    big = preset("simple", 8).with_fleet_size(11)
    kpis = policy.run_episode(policy.make_env(big, hours=0.3), 1)
    assert kpis.trucks == 11
    train(replace(TINY, steps=100, agent_id=True), mines, tmp_path / "ids", **quiet)
    with_ids = LearnedPolicy.load(tmp_path / "ids" / "checkpoints" / "best.pt")
    with pytest.raises(CheckpointError, match="trucks"):
        with_ids.make_env(big, hours=0.3)
    with pytest.raises(CheckpointError, match="does not fit"):
        policy.make_env(preset("moderate", 1), hours=0.3)


def test_corrupt_and_foreign_checkpoints_are_one_line_errors(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        LearnedPolicy.load(bad)
    other = tmp_path / "other.pt"
    torch.save({"hello": 1}, other)
    with pytest.raises(CheckpointError, match="not a pitfleet-checkpoint"):
        LearnedPolicy.load(other)
    with pytest.raises(CheckpointError, match="does not exist"):
        LearnedPolicy.load(tmp_path / "none.pt")


def test_config_overrides_are_checked():
    assert config_from_dict({"lr": 1, "eval_seeds": [3]}).lr == 1.0
    with pytest.raises(ConfigError, match="unknown key 'lrate'"):
        config_from_dict({"lrate": 0.1})
    with pytest.raises(ConfigError, match="must be true or false"):
        config_from_dict({"double_q": 1})
    with pytest.raises(ConfigError, match="algo"):
        LearnConfig(algo="ppo")


def test_unrolling_a_sequence_equals_stepping_it():
    from pitfleet.learn import AgentNetwork

    torch.manual_seed(0)
    net = AgentNetwork(7, 16, 5)
    x = torch.randn(12, 3, 7)
    h = net.initial_state(3)
    stepped = []
    for t in range(12):
        q, h = net(x[t], h)
        stepped.append(q)
    assert torch.allclose(net.unroll(x, net.initial_state(3)), torch.stack(stepped), atol=1e-6)


def test_the_coordination_toy_punishes_trucks_that_pick_the_same_shovel():
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.learn.toy import coordination_mine
    from pitfleet.sim import SimConfig, simulate

    mine = coordination_mine(2)
    tons = {p: np.mean([simulate(mine, make_dispatcher(p), SimConfig(hours=1, seed=s)).tons_delivered
                        for s in range(6)]) for p in ("greedy", "random", "sptf")}
    assert tons["greedy"] < tons["random"] < tons["sptf"]  # both to one shovel < a coin flip < splitting


def test_behaviour_cloning_warm_start_fits_the_teacher(tmp_path, simple_mines):
    from pitfleet.dispatch import make_dispatcher

    mines, evals = simple_mines
    quiet = {"progress": False, "log": lambda _: None, "train_sets": [1], "eval_mines": evals}
    with pytest.raises(ConfigError, match="teacher"):
        train(replace(TINY, steps=50, bc_episodes=2), mines, tmp_path / "none", **quiet)
    result = train(replace(TINY, steps=50, bc_episodes=3, bc_epochs=60, bc_lr=3e-3), mines, tmp_path / "bc",
                   teacher=make_dispatcher("sptf"), **quiet)
    assert len(result.bc_losses) == 60 and result.bc_losses[-1] < 0.6 * result.bc_losses[0]


def test_suggestions_in_the_observation_train_and_evaluate(tmp_path, simple_mines):
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.experiments.evaluate import EvalTask, run_task

    mines, evals = simple_mines
    quiet = {"progress": False, "log": lambda _: None, "train_sets": [1], "eval_mines": evals}
    with pytest.raises(ConfigError, match="suggest"):
        train(replace(TINY, steps=50, suggest="sptf"), mines, tmp_path / "none", **quiet)
    train(replace(TINY, steps=100, suggest="sptf"), mines, tmp_path / "s",
          make_suggester=lambda: make_dispatcher("sptf"), **quiet)
    path = tmp_path / "s" / "checkpoints" / "best.pt"
    policy = LearnedPolicy.load(path)
    from pitfleet.env import MineDispatchEnv

    plain = MineDispatchEnv(preset("simple", 8))
    assert policy.suggest == "sptf" and policy.obs_size == plain.obs_size + policy.n_actions - 1
    with pytest.raises(CheckpointError, match="sptf"):
        policy.make_env(preset("simple", 8), hours=0.3)
    env = policy.make_env(preset("simple", 8), hours=0.3, suggester=make_dispatcher("sptf"))
    assert env.obs_feature_names()[-1].startswith("suggest_")
    row = run_task(EvalTask(policy=str(path), mine="simple", test_set=8, seed=0, hours=0.3, trucks=None))
    assert row["tons_delivered"] >= 0


def test_windows_cover_episode_steps_and_keep_burn_in_out_of_the_loss():
    rng = np.random.default_rng(0)
    buffer = EpisodeBuffer(1, 30, 3, 4, 5, 6, rng)
    episodes = [fake_episode(steps, seed=steps) for steps in (25, 12)]
    for episode in episodes:
        buffer.insert(episode)
    batch = buffer.sample(64, window=6, burn_in=3)
    assert batch["obs"].shape == (64, 10, 3, 4) and batch["actions"].shape == (64, 9, 3)
    assert batch["filled"][:, :3].sum() < batch["filled"][:, 3:].sum()
    for b in range(64):
        steps = np.flatnonzero(batch["filled"][b])
        assert 1 <= len(steps) <= 6 and np.all(np.diff(steps) == 1)
        # the window's real steps are a contiguous piece of one stored episode, with its next observation
        source = [e for e in episodes if any(np.array_equal(batch["obs"][b, steps[0]], o) for o in e.obs)]
        assert source, "window does not come from a stored episode"
        e = source[0]
        t0 = next(t for t in range(len(e.actions)) if np.array_equal(e.obs[t], batch["obs"][b, steps[0]]))
        for k, s in enumerate(steps):
            assert np.array_equal(batch["actions"][b, s], e.actions[t0 + k])
            assert np.array_equal(batch["obs"][b, s + 1], e.obs[t0 + k + 1])
        first = t0 - steps[0]
        want_last = e.actions[first - 1] if first > 0 else np.full(3, -1)
        assert np.array_equal(batch["last0"][b], want_last)
    learner = Learner(replace(TINY, algo="qmix"), SIZES_3456, torch.device("cpu"))
    loss, _ = learner.loss(batch)
    garbage = {k: v.copy() for k, v in batch.items()}
    garbage["rewards"][batch["filled"] == 0] = 1e6  # burn-in and after-window rewards never enter the loss
    assert torch.isclose(loss, learner.loss(garbage)[0])


def test_site_head_scores_every_site_with_the_same_weights():
    from pitfleet.env import MineDispatchEnv
    from pitfleet.learn.learner import make_agent

    env = MineDispatchEnv(preset("simple", 2))
    names, sites = env.obs_feature_names(), env.sites
    agent = make_agent(LearnConfig(prior="none"), env.spec)
    head = agent.site_head
    assert head is not None and head.index.shape == (env.n_actions - 1, 6)
    plain = make_agent(LearnConfig(prior="none", site_head=False), env.spec)
    assert plain.site_head is None
    obs = torch.as_tensor(env.get_obs_array())
    h = torch.randn(obs.shape[0], LearnConfig().hidden)
    q = head(h, obs)
    assert q.shape == (obs.shape[0], env.n_actions) and (q[:, 0] == 0).all()
    # swap every feature of sites A and B: their terms swap, the others stay
    a, b = sites.index("A"), sites.index("B")
    swapped = obs.clone()
    for f in ("travel_time", "seen", "queue", "inbound", "busy", "wait"):
        ia, ib = names.index(f"{f}_A"), names.index(f"{f}_B")
        swapped[:, [ia, ib]] = obs[:, [ib, ia]]
    q2 = head(h, swapped)
    k = env.config.k_routes
    block = lambda s: slice(1 + s * k, 1 + (s + 1) * k)  # noqa: E731
    assert torch.allclose(q2[:, block(a)], q[:, block(b)]) and torch.allclose(q2[:, block(b)], q[:, block(a)])
    c = sites.index("C")
    assert torch.allclose(q2[:, block(c)], q[:, block(c)])


def test_checkpoints_from_before_the_site_head_still_load(tmp_path, simple_mines):
    from pitfleet.learn.checkpoint import load_checkpoint, save_checkpoint

    mines, evals = simple_mines
    train(replace(TINY, steps=100, site_head=False), mines, tmp_path / "r", progress=False, log=lambda _: None,
          train_sets=[1], eval_mines=evals)
    data = load_checkpoint(tmp_path / "r" / "checkpoints" / "best.pt")
    del data["config"]["site_head"]  # written before the field existed
    save_checkpoint(data, tmp_path / "old.pt")
    policy = LearnedPolicy.load(tmp_path / "old.pt")
    assert policy.cfg.site_head is False and policy.agent.site_head is None


def test_checkpoints_with_the_old_spaces_dict_still_load_and_resume(tmp_path, simple_mines):
    """Before EnvSpec, train wrote the env's shape as a ``spaces`` dict: such checkpoints load and resume."""
    from pitfleet.learn.checkpoint import load_checkpoint, save_checkpoint

    mines, evals = simple_mines
    cfg = replace(TINY, steps=120, eval_every=1, eval_hours=0.1)
    quiet = {"progress": False, "log": lambda _: None, "train_sets": [1], "eval_mines": evals}
    full = train(cfg, mines, tmp_path / "a", **quiet)
    train(cfg, mines, tmp_path / "r", stop_after_rounds=1, **quiet)
    checkpoints = tmp_path / "r" / "checkpoints"
    for name in ("best.pt", "last.pt"):
        data = load_checkpoint(checkpoints / name)
        spec = data.pop("spec")
        data["spaces"] = {"n_agents": spec["n_agents"], "obs_size": spec["obs_size"],
                          "state_size": spec["state_size"], "n_actions": spec["n_actions"],
                          "sites": list(spec["sites"]), "obs_features": list(spec["obs_features"]),
                          "k_routes": spec["k_routes"]}
        save_checkpoint(data, checkpoints / name)
    assert "spec" not in load_checkpoint(checkpoints / "last.pt")
    policy = LearnedPolicy.load(checkpoints / "best.pt")
    env = policy.make_env(preset("simple", 9), hours=0.3)
    assert policy.spec == env.spec and policy.agent.site_head is not None
    bigger = {1: preset("simple", 1).with_fleet_size(9)}
    with pytest.raises(CheckpointError, match="was trained with n_agents 6, this mine gives 9"):
        train(cfg, bigger, tmp_path / "r", resume=True, **{**quiet, "eval_mines": bigger})
    resumed = train(cfg, mines, tmp_path / "r", resume=True, **quiet)
    assert resumed.losses == full.losses and resumed.steps == full.steps
    assert "spaces" not in load_checkpoint(checkpoints / "last.pt")  # written anew with its spec


def test_a_checkpoint_without_an_env_spec_is_incomplete():
    from pitfleet.learn.checkpoint import checkpoint_spec

    with pytest.raises(CheckpointError, match=r"old\.pt is incomplete \(KeyError: 'spec'\)"):
        checkpoint_spec({"config": {}}, "old.pt")
    with pytest.raises(CheckpointError, match=r"incomplete .*sites must be a list of names"):
        LearnedPolicy({"config": {}, "spaces": {"n_agents": 1, "obs_size": 1, "state_size": 1, "n_actions": 1,
                                                "sites": "ABC"}}, "old.pt")


def test_site_head_acting_path_equals_the_training_path():
    from pitfleet.learn.networks import SiteHead

    torch.manual_seed(0)
    index = torch.randint(0, 20, (7, 4))
    extra = torch.eye(7)[:, :3]
    head = SiteHead(16, index, extra, 8)
    h, obs = torch.randn(5, 16), torch.randn(5, 20)
    slow = head(h, obs)
    head.freeze(20)
    with torch.no_grad():
        assert torch.allclose(slow, head(h, obs), atol=1e-5)
    head.thaw()
    with torch.no_grad():
        head.out.weight.add_(1.0)
        assert not torch.allclose(slow, head(h, obs), atol=1e-3)


@pytest.mark.parametrize("algo", ["qmix", "qmix_gmm"])
def test_policy_fast_acting_path_takes_the_training_paths_actions(algo):
    """LearnedPolicy.act (numpy inputs, frozen fused network, numpy masked argmax) against the reference:
    learner.build_inputs, the unfrozen agent network and masked_argmax, step by step through a shift."""

    from pitfleet.env import EnvConfig, MineDispatchEnv
    from pitfleet.learn import Learner

    env = MineDispatchEnv(preset("moderate", 2), EnvConfig(hours=1.0))
    cfg = LearnConfig(algo=algo, agent_id=True, hidden=16, seed=3, prior="none")
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    if algo == "qmix_gmm":  # a real fit, so the posterior is not the unfitted constant 1/K
        from pitfleet.learn.gmm import GMMSettings, fit_gmm

        encoder = learner.agent.encoder
        rng = np.random.default_rng(0)
        sample = rng.normal(size=(300, len(encoder.features)))
        encoder.load_params(fit_gmm(sample, GMMSettings(k=cfg.gmm_k)))
    checkpoint = {"config": cfg.to_dict(), "learner": learner.state_dict(), "env_config": {},
                  "spec": env.spec.to_dict()}
    assert policy_acts_as_its_network(cfg, env, learner, LearnedPolicy(checkpoint, "test")) > 20


def test_recorded_rollouts_hold_what_the_agents_saw_at_every_step():
    """A rollout's stored observations and masks are those of each step, not the last step's repeated (the
    runner steps several envs through one reused array)."""
    from pitfleet.env import EnvConfig, MineDispatchEnv
    from pitfleet.learn.runner import Runner

    mine = preset("simple", 1)
    cfg = replace(TINY, hidden=8)
    learner = Learner(cfg, MineDispatchEnv(mine, EnvConfig(hours=0.3)).spec, torch.device("cpu"))
    runner = Runner(cfg, learner.agent, lambda slot, t: MineDispatchEnv(mine, EnvConfig(hours=0.3)),
                    torch.device("cpu"))
    results = runner.run([1, 2], [None, None], 1.0, np.random.default_rng(0))
    for seed, result in zip((1, 2), results, strict=True):
        e = result.episode
        replay = MineDispatchEnv(mine, EnvConfig(hours=0.3))
        replay.reset(seed)
        for t in range(len(e.actions)):
            np.testing.assert_array_equal(e.obs[t], replay.get_obs_array())
            np.testing.assert_array_equal(e.avail[t], replay.get_avail_actions())
            np.testing.assert_array_equal(e.state[t], replay.get_state())
            replay.step(e.actions[t])
        np.testing.assert_array_equal(e.obs[-1], replay.get_obs_array())


def policy_acts_as_its_network(cfg: LearnConfig, env, learner, policy: LearnedPolicy) -> int:
    """Step a shift (seed 1) checking that ``policy.act`` and ``policy.agent_inputs`` give what the learner's
    unfrozen agent network does through ``build_inputs`` and ``masked_argmax``; the steps compared."""
    import copy

    from pitfleet.learn import masked_argmax
    from pitfleet.learn.learner import build_inputs

    reference = copy.deepcopy(learner.agent).eval()
    env.reset(1)
    policy.reset(env.n_agents)
    h, last = reference.initial_state(env.n_agents), torch.full((env.n_agents,), -1, dtype=torch.long)
    steps = 0
    with torch.no_grad():
        while True:
            obs, masks = env.get_obs_array(), env.get_avail_actions()
            inputs = build_inputs(cfg, torch.as_tensor(obs).unsqueeze(0), last.unsqueeze(0), env.n_actions)[0]
            np.testing.assert_array_equal(policy.agent_inputs(obs), inputs.numpy())
            q, h = reference(inputs, h)
            last = masked_argmax(q, torch.as_tensor(masks))
            np.testing.assert_array_equal(policy.act(obs, masks), last.numpy())
            steps += 1
            _, terminated, truncated, _ = env.step(last.numpy())
            if terminated or truncated:
                break
    return steps
