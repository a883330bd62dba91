"""The residual prior (``LearnConfig.prior``): untrained, the greedy policy is the heuristic; the correction
starts at zero and learns; runs with it resume and evaluate; the fast acting path agrees."""

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch

from pitfleet.dispatch import make_dispatcher
from pitfleet.env import EnvConfig, MineDispatchEnv
from pitfleet.env.adapter import DispatcherPolicy
from pitfleet.env.observe import decode_prior_cost, encode_prior_cost
from pitfleet.errors import ConfigError
from pitfleet.learn import LearnConfig, LearnedPolicy, Learner, masked_argmax, train
from pitfleet.learn.checkpoint import load_checkpoint
from pitfleet.learn.config import load_config
from pitfleet.learn.learner import build_inputs, gate_to_prior
from pitfleet.mine import preset
from pitfleet.sim.shift import simulate
from pitfleet.sim.state import SimConfig

PRIOR = LearnConfig(prior="sptf", hidden=16, site_head_width=8, mixer_embed=8, seed=5)
TINY = replace(PRIOR, steps=400, hours=0.3, n_envs=2, batch_size=4, updates_per_round=2, hypernet_embed=16,
               eval_every=1, eval_seeds=(0,), eval_hours=0.3, eps_anneal_steps=300, buffer_mb=8, target_interval=2,
               prior_margin=0.5, prior_margin_steps=300)


def untrained_policy(cfg: LearnConfig, mine, window: float) -> LearnedPolicy:
    """The policy of a checkpoint written before any update, for an env with this decision window."""
    settings = cfg.env_config(decision_window_s=window)
    env = MineDispatchEnv(mine, settings)
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    env_config = {"decision_window_s": window, "hours": 1.0, "sensing_radius_cells": cfg.sensing_radius_cells,
                  "wait_action": cfg.wait_action, "suggest": "", "prior_features": settings.prior_features,
                  "prior_scale_s": settings.prior_scale_s}
    return LearnedPolicy({"config": cfg.to_dict(), "learner": learner.state_dict(), "env_config": env_config,
                          "spec": env.spec.to_dict()}, "untrained")


@pytest.mark.parametrize(("algo", "window"), [("qmix", 0.0), ("qmix_gmm", 0.0), ("qmix", 30.0)])
def test_the_untrained_prior_policy_is_sptf_over_a_whole_shift(algo, window):
    """At every step each deciding truck's greedy action is the one ``sptf`` picks for it (trucks deciding
    ahead, in a decision window, take NOOP, as ``DispatcherPolicy`` gives them); with no window the shift's
    KPIs are those of ``simulate`` under ``sptf``."""
    mine = preset("moderate", 7)
    acts_as_dispatcher_over_a_shift(untrained_policy(replace(PRIOR, algo=algo), mine, window), mine, window)


def acts_as_dispatcher_over_a_shift(policy: LearnedPolicy, mine, window: float, name: str = "sptf",
                              min_decisions: int = 100) -> None:
    """Check ``policy`` against the dispatcher ``name`` over a 1-hour shift (seed 3), truck by truck and step
    by step (a policy that reads ``name``'s suggestions gets its own suggester)."""
    env = policy.make_env(mine, hours=1.0, suggester=make_dispatcher(name) if policy.suggest else None)
    reference = DispatcherPolicy(make_dispatcher(name))
    env.reset(3)
    reference.reset(env)
    policy.reset(env.n_agents)
    decisions = 0
    while True:
        theirs = reference.actions(env)
        ours = policy.act(env.get_obs_array(), env.get_avail_actions())
        asked = env.deciding + env.planning
        np.testing.assert_array_equal(ours[asked], theirs[asked])
        decisions += len(env.deciding)
        _, terminated, truncated, _ = env.step(ours)
        if terminated or truncated:
            break
    assert decisions > min_decisions and env.invalid_actions == 0
    if window == 0:
        kpis = simulate(mine, make_dispatcher(name), SimConfig(hours=1.0, seed=3))
        assert env.kpis().tons_delivered == kpis.tons_delivered


def test_prior_costs_are_sptf_scores_and_encode_into_the_observation_range():
    mine = preset("difficult", 7)
    env = MineDispatchEnv(mine, EnvConfig(hours=0.5, decision_window_s=0, prior_features="sptf"))
    names = env.obs_feature_names()
    prior = [names.index("prior_noop")] + [names.index("prior_" + a.replace("/", "_")) for a in env.action_names()[1:]]
    assert len(prior) == env.n_actions and names[-1] == names[prior[-1]] and env.obs_size == len(names)
    sptf = make_dispatcher("sptf")
    obs = env.get_obs_array()
    assert obs.min() >= -1 and obs.max() <= 1
    for i in env.deciding:
        costs = decode_prior_cost(obs[i, prior]) * env.config.prior_scale_s
        masks = env.get_avail_actions()[i]
        for site in env.view.legal_sites(i):
            if site in env.sites and np.isfinite(sptf.score(env.view, i, site)):
                action = env.encode(i, type(env.decode(i, 1))(site, 0))
                assert costs[action] == pytest.approx(sptf.score(env.view, i, site), rel=1e-6)
                assert masks[action] and costs[action + 1] >= costs[action]  # route 1 is no faster
        assert costs[0] > costs[1:][masks[1:] > 0].min()  # a deciding truck's NOOP costs more than going
    x = np.array([0.0, 1.0, 600.0, 3600.0, np.inf])
    np.testing.assert_allclose(decode_prior_cost(encode_prior_cost(x, 600.0)) * 600.0, x, rtol=1e-6)
    assert encode_prior_cost(x, 600.0).tolist()[:3] == [-1.0, pytest.approx(-1 + 2 / 601), 0.0]


def test_prior_settings_are_checked():
    for bad in ({"prior": "lp"}, {"prior_beta": 0.0}, {"prior_beta": float("nan")}, {"prior_l2": -1.0},
                {"prior_margin": 1e9}, {"prior_margin_steps": 0}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            LearnConfig(**bad)
    with pytest.raises(ConfigError, match="prior_features"):
        EnvConfig(prior_features="lp")
    with pytest.raises(ConfigError, match="prior_features"):
        EnvConfig(mode="grid", prior_features="sptf")
    with pytest.raises(ConfigError, match="prior_scale_s"):
        EnvConfig(prior_scale_s=0.0)
    plain = MineDispatchEnv(preset("simple", 1), EnvConfig(hours=0.2))  # no cost features
    with pytest.raises(ConfigError, match="prior: 'sptf' needs the env's heuristic cost features"):
        Learner(PRIOR, plain.spec, torch.device("cpu"))
    assert LearnConfig().prior == "sptf" and LearnConfig().env_config().prior_features == "sptf"  # the default
    assert LearnConfig(prior="none").env_config().prior_features == "none"
    assert PRIOR.env_config().prior_features == "sptf"


def rollout_batch(learner: Learner, env: MineDispatchEnv, seed: int = 0) -> dict[str, np.ndarray]:
    """One epsilon-1 episode of ``env`` as a batch of one whole episode."""
    from pitfleet.learn import EpisodeBuffer
    from pitfleet.learn.runner import Runner

    runner = Runner(learner.cfg, learner.agent, lambda s, t: env, torch.device("cpu"))
    episode = runner.run([seed], [None], 1.0, np.random.default_rng(seed))[0].episode
    buffer = EpisodeBuffer(64, len(episode.actions), env.n_agents, env.obs_size, env.state_size, env.n_actions,
                           np.random.default_rng(0))
    buffer.insert(episode)
    return buffer.sample(2)


def test_the_correction_starts_at_zero_and_moves_with_training():
    env = MineDispatchEnv(preset("simple", 1), PRIOR.env_config(hours=0.3))
    learner = Learner(replace(PRIOR, prior_margin=0.5, prior_margin_steps=10), env.spec, torch.device("cpu"))
    batch = rollout_batch(learner, env)
    obs, actions = torch.as_tensor(batch["obs"]), torch.as_tensor(batch["actions"])
    with torch.no_grad():
        correction, prior, _ = learner.q_parts(learner.agent, obs, actions)
    assert prior is not None and torch.count_nonzero(correction) == 0 and (prior <= 0).all()
    first = learner.update(batch, env_steps=0)
    assert first["correction_rms"] == 0 and first["margin_loss"] > 0
    for _ in range(5):
        stats = learner.update(batch, env_steps=20)  # past prior_margin_steps: no margin loss
    assert "margin_loss" not in stats
    with torch.no_grad():
        moved, prior_after, _ = learner.q_parts(learner.agent, obs, actions)
        q = learner.q_values(learner.agent, obs, actions)
    assert torch.equal(prior_after, prior) and moved.abs().max() > 1e-4 and stats["correction_rms"] > 0
    legal = torch.as_tensor(batch["avail"]) > 0
    torch.testing.assert_close(q[legal], (moved + prior)[legal])
    # the L2 penalty is prior_l2 x the mean squared correction over the legal actions of the trained steps
    penalised = replace(learner.cfg, prior_l2=2.0, prior_margin=0.0)
    plain = replace(penalised, prior_l2=0.0)
    learner.cfg = penalised
    with torch.no_grad():
        with_l2 = learner.loss(batch, env_steps=20)[0]
        learner.cfg = plain
        without = learner.loss(batch, env_steps=20)[0]
    trained = (legal[:, :-1] & (torch.as_tensor(batch["filled"]) > 0)[..., None, None])
    torch.testing.assert_close(with_l2 - without, 2.0 * (moved[:, :-1][trained] ** 2).mean())


@pytest.mark.slow
def test_a_prior_run_resumes_exactly_and_its_checkpoint_evaluates(tmp_path):
    mines, evals = {1: preset("simple", 1), 2: preset("simple", 2)}, {7: preset("simple", 7)}
    quiet = {"progress": False, "log": lambda _: None, "train_sets": [1, 2], "eval_mines": evals}
    a = train(TINY, mines, tmp_path / "a", **quiet)
    train(TINY, mines, tmp_path / "c", stop_after_rounds=2, **quiet)
    c = train(TINY, mines, tmp_path / "c", resume=True, **quiet)
    assert c.losses == a.losses and c.steps == a.steps and np.isfinite(a.losses).all()
    last = load_checkpoint(tmp_path / "c" / "checkpoints" / "last.pt")
    assert last["env_config"]["prior_features"] == "sptf" and last["config"]["prior"] == "sptf"
    assert torch.count_nonzero(last["learner"]["agent"]["fc2.weight"]) > 0  # the correction has learnt
    policy = LearnedPolicy.load(tmp_path / "c" / "checkpoints" / "last.pt")
    env = policy.make_env(preset("simple", 9), hours=0.3)
    assert env.config.prior_features == "sptf" and env.config.decision_window_s == TINY.decision_window_s
    assert policy.run_episode(env, 0).tons_delivered > 0


@pytest.mark.parametrize("algo", ["qmix", "qmix_gmm"])
def test_prior_policy_fast_acting_path_takes_the_training_paths_actions(algo):
    """LearnedPolicy.act (frozen fused network, numpy inputs and argmax) against build_inputs, the unfrozen
    network and masked_argmax, with the prior on and a correction that is not zero."""
    env = MineDispatchEnv(preset("moderate", 2), replace(PRIOR, algo=algo).env_config(hours=0.5))
    cfg = replace(PRIOR, algo=algo, agent_id=True)
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    with torch.no_grad():  # a correction as large as the prior's gaps, so both parts decide
        learner.agent.fc2.weight.normal_(0.0, 0.5)
        assert learner.agent.site_head is not None
        learner.agent.site_head.out.weight.normal_(0.0, 0.5)
    checkpoint = {"config": cfg.to_dict(), "learner": learner.state_dict(), "env_config": {},
                  "spec": env.spec.to_dict()}
    policy = LearnedPolicy(checkpoint, "test")
    reference = copy.deepcopy(learner.agent).eval()
    env.reset(1)
    policy.reset(env.n_agents)
    h, last = reference.initial_state(env.n_agents), torch.full((env.n_agents,), -1, dtype=torch.long)
    steps = differ = 0
    prior = reference.prior
    assert prior is not None
    with torch.no_grad():
        while True:
            obs, masks = env.get_obs_array(), env.get_avail_actions()
            inputs = build_inputs(cfg, torch.as_tensor(obs).unsqueeze(0), last.unsqueeze(0), env.n_actions)[0]
            q, h = reference(inputs, h)
            last = masked_argmax(q, torch.as_tensor(masks))
            np.testing.assert_array_equal(policy.act(obs, masks), last.numpy())
            differ += int((masked_argmax(prior(torch.as_tensor(obs)), torch.as_tensor(masks)) != last).sum())
            steps += 1
            _, terminated, truncated, _ = env.step(last.numpy())
            if terminated or truncated:
                break
    assert steps > 20 and differ > 0  # the correction changed some choices


def test_prior_targets_bootstrap_on_the_priors_next_action_not_the_best_one():
    """``target_policy = "prior"`` evaluates the heuristic: the target's next-step value is the target
    network's Q of the action the prior picks there. Raising every other action's target Q leaves the loss
    unchanged (it changes Q learning's), raising only the prior's action changes it."""
    env = MineDispatchEnv(preset("simple", 1), PRIOR.env_config(hours=0.3))
    cfg = replace(PRIOR, prior_margin=0.0, prior_l2=0.0, td_lambda=0.5, target_policy="prior")
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    batch = rollout_batch(learner, env)
    obs, actions = torch.as_tensor(batch["obs"]), torch.as_tensor(batch["actions"])
    with torch.no_grad():
        _, prior, _ = learner.q_parts(learner.agent, obs, actions)
    assert prior is not None
    avail = torch.as_tensor(batch["avail"]).long()
    avail[..., 0] = torch.where(avail.sum(-1) == 0, torch.ones_like(avail[..., 0]), avail[..., 0])
    choice = torch.nn.functional.one_hot(masked_argmax(prior, avail), env.n_actions).bool()
    assert (choice & (avail > 0)).sum() > 0 and ((avail > 0) & ~choice).sum() > 0  # both kinds are present
    original = learner.q_values_with_states

    def raised(where: torch.Tensor):
        def q_values_with_states(network, *args, **kwargs):
            q, states = original(network, *args, **kwargs)
            if network is learner.target_agent:
                q = q + 100.0 * where
            return q, states
        return q_values_with_states

    def loss_with(where: torch.Tensor | None, target_policy: str) -> float:
        # plain max for Q learning: double Q would pick the online argmax, the prior's choice while untrained
        learner.cfg = replace(cfg, target_policy=target_policy, double_q=target_policy == "prior")
        learner.q_values_with_states = original if where is None else raised(where)  # type: ignore[method-assign]
        with torch.no_grad():
            return float(learner.loss(batch)[0])

    others = ((avail > 0) & ~choice).float()
    assert loss_with(others, "prior") == pytest.approx(loss_with(None, "prior"), rel=1e-6)
    assert loss_with(others, "greedy") > 10 * loss_with(None, "greedy")
    assert loss_with(choice.float(), "prior") > 10 * loss_with(None, "prior")
    with pytest.raises(ConfigError, match="target_policy"):
        LearnConfig(prior="none", prior_margin=0.0, target_policy="prior")
    with pytest.raises(ConfigError, match="target_policy"):
        LearnConfig(target_policy="sarsa")


def test_td_weight_zero_leaves_only_the_priors_losses():
    """With ``td_weight = 0`` the loss is the L2 and margin losses alone: rewards no longer enter it; with the
    default weight 1 they do. A weight of 0 needs a prior, a margin and a teacher (nothing else would learn)."""
    env = MineDispatchEnv(preset("simple", 1), PRIOR.env_config(hours=0.3))
    cfg = replace(PRIOR, prior_margin=0.5, prior_margin_steps=10_000, prior_teacher="rollout", td_weight=0.0)
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    batch = rollout_batch(learner, env)
    torch.manual_seed(0)
    with torch.no_grad():  # move the correction off zero, so every loss term is live
        for p in learner.agent.fc2.parameters():
            p.add_(0.1 * torch.randn_like(p))
    louder = dict(batch, rewards=batch["rewards"] * 50.0 + 3.0)

    def loss(b: dict, weight: float) -> float:
        learner.cfg = replace(cfg, td_weight=weight)
        with torch.no_grad():
            return float(learner.loss(b, env_steps=0)[0])

    assert loss(louder, 0.0) == pytest.approx(loss(batch, 0.0), rel=1e-6) and loss(batch, 0.0) > 0
    assert loss(louder, 1.0) > 10 * loss(batch, 1.0)
    for bad in (dict(td_weight=0.0), dict(td_weight=0.0, prior_teacher="rollout", prior_margin=0.0),
                dict(td_weight=1.5), dict(td_weight=-0.1)):
        with pytest.raises(ConfigError, match="td_weight"):
            replace(PRIOR, **bad)


def test_gate_to_prior_departs_only_where_the_learned_gain_exceeds_the_gate():
    q = np.array([[0.0, 1.0, 1.4, 0.2], [0.0, 2.0, 0.5, 3.0]])
    prior_q = np.array([[-9.0, -1.0, -2.0, -3.0], [-9.0, -1.0, -2.0, -0.5]])
    avail = np.array([[0, 1, 1, 1], [0, 1, 1, 0]])  # the prior's best (action 3) is illegal in the second row
    assert gate_to_prior(q, prior_q, avail, 0.0) is q
    gated = gate_to_prior(q, prior_q, avail, 0.5)  # the prior picks 1 in both rows
    np.testing.assert_array_equal(np.where(avail > 0, gated, -np.inf).argmax(-1), [1, 1])
    np.testing.assert_array_equal(q, [[0.0, 1.0, 1.4, 0.2], [0.0, 2.0, 0.5, 3.0]])  # not changed in place
    looser = gate_to_prior(q, prior_q, avail, 0.3)  # action 2's gain of 0.4 passes a gate of 0.3
    np.testing.assert_array_equal(np.where(avail > 0, looser, -np.inf).argmax(-1), [2, 1])
    with pytest.raises(ConfigError, match="prior_gate"):
        LearnConfig(prior="none", prior_margin=0.0, prior_gate=1.0)
    with pytest.raises(ConfigError, match="prior_gate"):
        replace(PRIOR, prior_gate=-1.0)


def test_a_wide_gate_keeps_a_trained_correction_on_sptf_over_a_whole_shift():
    """A correction moved far off zero changes the greedy policy; a gate wider than any learned difference
    puts every deciding truck back on ``sptf``'s choice, truck by truck, step by step."""
    mine = preset("moderate", 7)
    policy = untrained_policy(replace(PRIOR, prior_gate=1000.0), mine, 0.0)
    torch.manual_seed(1)
    with torch.no_grad():  # the site head's output layer carries the action-dependent part of the correction
        for p in (*policy.agent.fc2.parameters(), policy.agent.site_head.out.weight):
            p.add_(5.0 * torch.randn_like(p))
    policy.agent.freeze()
    acts_as_dispatcher_over_a_shift(policy, mine, 0.0)
    policy.cfg = replace(policy.cfg, prior_gate=0.0)
    with pytest.raises(AssertionError):
        acts_as_dispatcher_over_a_shift(policy, mine, 0.0)


@pytest.mark.slow
def test_gate_selection_keeps_the_gate_of_most_tons_in_best_pt(tmp_path):
    """After training, best.pt is evaluated at each candidate gate; the gate of most tons (the smallest of
    equals) goes into its config, and acting from the checkpoint gives the tons recorded for it. A resumed,
    finished run does not select again."""
    mines, evals = {1: preset("simple", 1)}, {7: preset("simple", 7)}
    quiet = {"progress": False, "log": lambda _: None, "train_sets": [1], "eval_mines": evals}
    cfg = replace(TINY, gate_candidates=(1000.0, 0.5))
    train(cfg, mines, tmp_path / "r", **quiet)
    best = tmp_path / "r" / "checkpoints" / "best.pt"
    data = load_checkpoint(best)
    selection = data["gate_selection"]
    assert selection["gates"] == [0.0, 0.5, 1000.0]
    tons = dict(zip(selection["gates"], selection["tons"], strict=True))
    top = max(tons.values())
    assert selection["chosen"] == min(g for g, t in tons.items() if t == top)
    assert data["config"]["prior_gate"] == selection["chosen"]
    assert tons[0.0] == data["best_eval"]
    for gate in selection["gates"]:
        policy = LearnedPolicy.load(best)
        policy.cfg = replace(policy.cfg, prior_gate=gate)
        assert policy.run_episode(policy.make_env(preset("simple", 7), hours=0.3), 0).tons_delivered == tons[gate]
    # a gate wider than any learned difference is the prior alone: sptf's own tons through the env
    untrained = untrained_policy(replace(PRIOR, prior_gate=0.0), preset("simple", 7), TINY.decision_window_s)
    env = untrained.make_env(preset("simple", 7), hours=0.3)
    assert untrained.run_episode(env, 0).tons_delivered == tons[1000.0]
    before = best.stat().st_mtime_ns
    train(cfg, mines, tmp_path / "r", resume=True, **quiet)
    assert best.stat().st_mtime_ns == before


def test_gate_candidates_are_checked_and_read_from_toml(tmp_path):
    with pytest.raises(ConfigError, match="gate_candidates"):
        LearnConfig(gate_candidates=(-1.0,))
    with pytest.raises(ConfigError, match="gate_candidates"):
        LearnConfig(gate_candidates=tuple(float(i) for i in range(17)))
    path = tmp_path / "c.toml"
    path.write_text("gate_candidates = [0, 2.5]\n", encoding="utf-8")
    assert load_config(path).gate_candidates == (0.0, 2.5)
    path.write_text('gate_candidates = ["wide"]\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="gate_candidates must be a list of numbers"):
        load_config(path)


def untrained_suggestion_policy(mine, name: str, suggester, window: float = 0.0) -> LearnedPolicy:
    """The untrained ``prior = "suggest"`` policy of ``name``'s suggestions, for an env with this decision
    window (``suggester``: the dispatcher object whose suggestions the env building it reads)."""
    cfg = replace(PRIOR, prior="suggest", suggest=name, prior_beta=1.0)
    settings = cfg.env_config(decision_window_s=window)
    env = MineDispatchEnv(mine, settings, suggest=suggester)
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    env_config = {"decision_window_s": window, "hours": 1.0, "sensing_radius_cells": cfg.sensing_radius_cells,
                  "wait_action": cfg.wait_action, "suggest": name, "prior_features": settings.prior_features,
                  "prior_scale_s": settings.prior_scale_s}
    return LearnedPolicy({"config": cfg.to_dict(), "learner": learner.state_dict(), "env_config": env_config,
                          "spec": env.spec.to_dict()}, "untrained")


@pytest.mark.parametrize(("name", "window"), [("lp_dispatch", 0.0), ("auction", 0.0), ("lp_dispatch", 30.0)])
def test_the_untrained_suggestion_prior_policy_is_its_dispatcher_over_a_whole_shift(name, window):
    """``prior = "suggest"``: each deciding truck's greedy action is the suggesting dispatcher's own choice,
    trucks deciding ahead wait; with no window the shift's KPIs are ``simulate``'s under that dispatcher."""
    mine = preset("simple", 7)
    policy = untrained_suggestion_policy(mine, name, make_dispatcher(name), window)
    acts_as_dispatcher_over_a_shift(policy, mine, window, name=name, min_decisions=50)


def test_a_suggestion_prior_needs_a_suggester():
    with pytest.raises(ConfigError, match="set suggest"):
        LearnConfig(prior="suggest")
    cfg = LearnConfig(prior="suggest", suggest="lp_dispatch")
    env = MineDispatchEnv(preset("simple", 7), cfg.env_config())
    with pytest.raises(ConfigError, match="suggestion features"):
        Learner(cfg, env.spec, torch.device("cpu"))


@pytest.mark.slow
def test_prior_selection_starts_from_the_candidate_of_most_tons(tmp_path):
    """Each candidate runs the evaluation grid before training; the one of most tons is the prior (``sptf``
    as its cost prior, any other as a suggestion prior); the checkpoint acts with it; a resumed run keeps it."""
    mines, evals = {1: preset("simple", 1)}, {7: preset("simple", 7)}
    lines: list[str] = []
    quiet = {"progress": False, "log": lines.append, "train_sets": [1], "eval_mines": evals,
             "make_dispatcher": make_dispatcher}
    cfg = replace(TINY, prior_candidates=("sptf", "fixed", "lp_dispatch"), gate_candidates=())
    train(cfg, mines, tmp_path / "r", **quiet)
    expected = {name: simulate(preset("simple", 7), make_dispatcher(name),
                               SimConfig(hours=TINY.eval_hours, seed=0)).tons_delivered
                for name in cfg.prior_candidates}
    chosen = max(cfg.prior_candidates, key=lambda n: expected[n])
    (said,) = [line for line in lines if line.startswith("prior selection")]
    assert said.endswith(f"the prior is {chosen}")
    saved = load_checkpoint(tmp_path / "r" / "checkpoints" / "last.pt")["config"]
    assert (saved["prior"], saved["suggest"]) == (("sptf", "") if chosen == "sptf" else ("suggest", chosen))
    policy = LearnedPolicy.load(tmp_path / "r" / "checkpoints" / "last.pt")
    assert policy.suggest == saved["suggest"]
    lines.clear()
    train(replace(cfg, steps=800), mines, tmp_path / "r", resume=True, **quiet)
    assert not [line for line in lines if line.startswith("prior selection")]
    assert load_checkpoint(tmp_path / "r" / "checkpoints" / "last.pt")["config"]["prior"] == saved["prior"]


def test_prior_selection_needs_known_dispatchers(tmp_path):
    mines = {1: preset("simple", 1)}
    cfg = replace(TINY, prior_candidates=("sptf", "no_such_rule"))
    with pytest.raises(ConfigError, match="prior_candidates: 'no_such_rule' is not a dispatcher"):
        train(cfg, mines, tmp_path / "r", progress=False, log=lambda _: None, train_sets=[1],
              make_dispatcher=make_dispatcher)


class _HoldsSome:
    """``auction``, except that an empty truck deciding in an odd minute of the shift is held (a wait)."""

    name = "holds_some"

    def __init__(self) -> None:
        self.inner = make_dispatcher("auction")

    def reset(self, rng: np.random.Generator) -> None:
        self.inner.reset(rng)

    def decide(self, view, trucks):
        from pitfleet.sim.state import WAIT

        out = self.inner.decide(view, trucks)
        odd = int(view.time_s // 60) % 2 == 1
        return {i: WAIT if odd and not view.truck(i).loaded else d for i, d in out.items()}


def test_a_suggestion_prior_holds_a_truck_its_dispatcher_holds():
    """With ``wait_action`` off a deciding truck may not hold, except where the suggesting dispatcher holds
    it: then NOOP is legal, and the untrained suggestion-prior policy holds it too, in the env and as a
    dispatcher in ``simulate`` (the same tons as the dispatcher itself)."""
    from pitfleet.learn.dispatcher import LearnedDispatcher

    mine = preset("simple", 7)
    policy = untrained_suggestion_policy(mine, "auction", _HoldsSome())
    assert not policy.cfg.wait_action
    env = policy.make_env(mine, hours=1.0, suggester=_HoldsSome())
    reference = DispatcherPolicy(_HoldsSome())
    env.reset(3)
    reference.reset(env)
    policy.reset(env.n_agents)
    holds = others = 0
    while True:
        theirs = reference.actions(env)
        masks = env.get_avail_actions()
        ours = policy.act(env.get_obs_array(), masks)
        asked = env.deciding
        np.testing.assert_array_equal(ours[asked], theirs[asked])
        for i in asked:
            if masks[i, 1:].any():
                holds += int(theirs[i] == 0)
                others += int(theirs[i] != 0)
                assert masks[i, 0] == (theirs[i] == 0)  # NOOP is legal only where the dispatcher holds
        _, terminated, truncated, _ = env.step(ours)
        if terminated or truncated:
            break
    assert holds > 10 and others > 10 and env.invalid_actions == 0
    expected = simulate(mine, _HoldsSome(), SimConfig(hours=1.0, seed=3)).tons_delivered
    assert env.kpis().tons_delivered == expected
    dispatcher = LearnedDispatcher(policy, mine, _HoldsSome())
    assert simulate(mine, dispatcher, dispatcher.sim_config(1.0, 3)).tons_delivered == expected


class _RouteBeyond:
    """Sends every deciding truck to the first site it may go to, by route ``route`` of that site."""

    name = "route_beyond"

    def __init__(self, route: int) -> None:
        self.route = route

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def decide(self, view, trucks):
        from pitfleet.sim.state import Decision

        engine = view.observed_engine()
        return {i: Decision(engine.legal_sites(engine.trucks[i])[0], self.route) for i in trucks}


@pytest.mark.parametrize("route", [-1, 3, 7])
def test_a_suggested_route_the_action_space_has_not_is_no_other_sites_action(route):
    """A decision's route outside 0..k_routes-1 names no action: it is neither suggested nor taught (it was
    read as a route of the next or the previous site), and ``encode`` says so."""
    mine = preset("simple", 7)
    settings = replace(PRIOR, prior="suggest", suggest="auction").env_config(decision_window_s=0.0)
    assert settings.k_routes == 3
    env = MineDispatchEnv(mine, settings, suggest=_RouteBeyond(route), teacher=_RouteBeyond(route))
    env.reset(0)
    asked = env.deciding
    assert asked
    assert (env._suggested[asked] == 0).all() and (env.teacher_actions()[asked] == -1).all()
    from pitfleet.sim.state import Decision

    with pytest.raises(ValueError, match="route"):
        env.encode(asked[0], Decision(env.sites[0], route))


class _PerRequest:
    """A dispatcher asked for one truck per call, as ``pitfleet serve`` asks it (one request per truck)."""

    def __init__(self, dispatcher) -> None:
        self.dispatcher, self.name = dispatcher, getattr(dispatcher, "name", "per_request")

    def reset(self, rng: np.random.Generator) -> None:
        self.dispatcher.reset(rng)

    def decide(self, view, trucks):
        return {i: self.dispatcher.decide(view, [i])[i] for i in trucks}


def test_a_served_suggestion_prior_answers_each_request_as_its_dispatcher_does():
    """Served truck by truck (``per_truck_requests``, as ``pitfleet serve`` does), the untrained suggestion
    prior follows what its dispatcher answers that request: ``auction`` asked for one truck, not the auction
    among the trucks asked earlier at the same moment (their answers are given already)."""
    from pitfleet.learn.dispatcher import LearnedDispatcher

    mine = preset("simple", 7)
    policy = untrained_suggestion_policy(mine, "auction", make_dispatcher("auction"))
    adapter = LearnedDispatcher(policy, mine, make_dispatcher("auction"), per_truck_requests=True)
    served = simulate(mine, _PerRequest(adapter), adapter.sim_config(1.0, 3))
    expected = simulate(mine, _PerRequest(make_dispatcher("auction")), SimConfig(hours=1.0, seed=3))
    assert served.tons_delivered == expected.tons_delivered
    assert served.to_dict() | {"policy": ""} == expected.to_dict() | {"policy": ""}


def test_prior_selection_shows_progress_and_names_its_grid(capsys, monkeypatch):
    """The lookaheads take seconds a shift, so the selection says what it runs and shows a progress line."""
    from pitfleet.learn.train import select_prior

    monkeypatch.setenv("PITFLEET_PROGRESS_INTERVAL_S", "1")
    cfg = replace(TINY, prior_candidates=("sptf", "auction"), eval_hours=0.1, eval_seeds=(0, 1))
    lines: list[str] = []
    chosen_cfg, maker = select_prior(cfg, {7: preset("simple", 7)}, make_dispatcher, None, lines.append,
                                     progress=True)
    assert lines[0] == ("choosing the prior: 2 dispatchers x 2 shifts of 0.1 h before training "
                        "(a lookahead takes seconds a shift)")
    assert lines[1].startswith("prior selection on the evaluation grid: sptf ")
    err = capsys.readouterr().err
    assert "4/4" in err and "prior selection" in err
    tons = {n: np.mean([simulate(preset("simple", 7), make_dispatcher(n), SimConfig(hours=0.1, seed=s)).tons_delivered
                        for s in (0, 1)]) for n in ("sptf", "auction")}
    best = "auction" if tons["auction"] > tons["sptf"] else "sptf"
    assert lines[1].endswith(f"the prior is {best}")
    assert maker is make_dispatcher
    assert (chosen_cfg.prior, chosen_cfg.suggest) == (("sptf", "") if best == "sptf" else ("suggest", "auction"))


def test_a_resume_with_other_prior_candidates_is_refused_before_any_selection_shift(tmp_path):
    """The resume check refuses changed candidates; the refusal comes before the selection simulates a shift
    (with a lookahead among them that is minutes of shifts for nothing)."""
    from pitfleet.learn.checkpoint import CheckpointError
    from pitfleet.learn.train import select_prior

    mines = {1: preset("simple", 1)}
    cfg = replace(TINY, prior_candidates=("sptf",), gate_candidates=())
    train(cfg, mines, tmp_path / "r", progress=False, log=lambda _: None, train_sets=[1], stop_after_rounds=1,
          make_dispatcher=make_dispatcher)
    asked: list[str] = []

    def counting(name: str):
        asked.append(name)
        return make_dispatcher(name)

    last = tmp_path / "r" / "checkpoints" / "last.pt"
    with pytest.raises(CheckpointError, match=r"prior_candidates differ .*was \['sptf'\]"):
        select_prior(replace(cfg, prior_candidates=("sptf", "rollout")), mines, counting, last, lambda _: None)
    assert asked == []
    kept, _ = select_prior(cfg, mines, counting, last, lambda _: None)  # the same candidates: kept, no shift
    assert kept.prior == load_checkpoint(last)["config"]["prior"] and asked == []


def test_the_selection_bar_names_each_candidate_before_its_shifts(monkeypatch):
    """While a candidate's first shift runs (a lookahead's take seconds) the bar names that candidate, not the
    one before it; the count reaches every shift."""
    import contextlib
    import importlib

    train_module = importlib.import_module("pitfleet.learn.train")  # the module (the package exports train())

    seen: list[tuple[str, int]] = []

    class Bar:
        done = 0
        description = ""

        def add_task(self, description, total):
            self.description = description
            return 0

        def update(self, job, advance=0, description=None):
            if description is not None:
                self.description = description
            self.done += advance
            seen.append((self.description, self.done))

    monkeypatch.setattr(train_module, "_progress_bar", lambda label: contextlib.nullcontext(Bar()))
    cfg = replace(TINY, prior_candidates=("sptf", "auction"), eval_hours=0.1, eval_seeds=(0, 1))
    levels = train_module.prior_levels(cfg, {7: preset("simple", 7)}, make_dispatcher, lambda _: None,
                                       progress=True)
    assert list(levels) == ["sptf", "auction"]
    assert ("prior selection: auction", 2) in seen  # named when sptf's 2 shifts are done, before auction's run
    assert ("prior selection: sptf", 3) not in seen and seen[-1] == ("prior selection: auction", 4)
