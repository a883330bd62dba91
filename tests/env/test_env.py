"""The multi-agent env: API conformance, masks that the simulator honours, invalid actions, determinism."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

from pitfleet.dispatch import make_dispatcher
from pitfleet.env import NOOP, DispatcherPolicy, EnvConfig, MineDispatchEnv, parallel_env
from pitfleet.errors import ConfigError
from pitfleet.mine import preset
from pitfleet.sim import SimConfig, simulate


def random_episode(env, rng, steps=None):
    """Uniformly random legal actions; returns (total reward, steps, last info)."""
    total, n, info = 0.0, 0, {}
    while steps is None or n < steps:
        masks = env.get_avail_actions()
        actions = [int(rng.choice(np.flatnonzero(m))) for m in masks]
        reward, done, _, info = env.step(actions)
        total += reward
        n += 1
        if done:
            break
    return total, n, info


def test_parallel_api_and_seed_tests_pass_with_warnings_as_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(parallel_env(mine="simple", test_set=2, hours=0.5), num_cycles=300)
        parallel_seed_test(lambda: parallel_env(mine="moderate", test_set=3, hours=0.5, trucks=6))


def test_parallel_env_contract():
    env = parallel_env(mine="moderate", test_set=3, hours=0.5)
    obs, infos = env.reset(seed=0, options={"something": "unknown"})  # unknown option keys are ignored
    assert set(obs) == set(env.possible_agents) == {f"truck_{i}" for i in range(env.core.n_agents)}
    first = obs["truck_0"]
    assert first["observation"].dtype == np.float32 and first["action_mask"].dtype == np.int8
    assert env.observation_space("truck_0") is env.observation_space("truck_0")
    assert env.state().shape == env.state_space.shape
    for agent in env.agents:
        assert obs[agent]["action_mask"].sum() >= 1
    actions = {a: env.core.n_actions - 1 for a in env.agents}  # a dump: masked out for the empty trucks
    _, rewards, _terms, _truncs, infos = env.step(actions)
    assert any(info["invalid_action"] for info in infos.values())
    assert len(set(rewards.values())) == 1  # one team reward


def test_gymnasium_registration_and_check_env():
    env = gymnasium.make("pitfleet/MineDispatch-v0", mine="simple", test_set=1, hours=0.3)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    n = env.unwrapped.n_agents
    assert isinstance(env.action_space, gymnasium.spaces.Tuple) and len(env.action_space) == n
    assert isinstance(env.observation_space, gymnasium.spaces.Tuple) and len(obs) == n
    assert info == {}  # numbers only: the masks and the state are methods
    assert env.unwrapped.get_avail_actions().shape == (n, env.unwrapped.core.n_actions)
    assert env.unwrapped.get_state().shape == (env.unwrapped.core.state_size,)
    # external code that ignores masks: masked-out actions act as NOOP and are counted
    total_invalid = 0
    for _ in range(30):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert isinstance(reward, float)
        total_invalid += info["invalid_actions"]
        if terminated or truncated:
            break
    assert total_invalid > 0


def test_every_masked_in_action_is_executable():
    # The simulator rejects illegal decisions with ValueError; a masked-in action never triggers it.
    rng = np.random.default_rng(0)
    for difficulty in ("simple", "moderate", "difficult"):
        env = MineDispatchEnv(preset(difficulty, 4), EnvConfig(hours=2, decision_window_s=60.0, strict=True))
        env.reset(seed=1)
        _, steps, info = random_episode(env, rng)
        assert steps > 10
        assert env.invalid_actions == 0
        assert "kpis" not in info and env.kpis().tons_delivered > 0


def test_masks_never_all_zero_and_only_noop_for_trucks_not_deciding():
    env = MineDispatchEnv(preset("moderate", 2), EnvConfig(hours=1))
    env.reset(seed=4)
    rng = np.random.default_rng(1)
    for _ in range(50):
        masks = env.get_avail_actions()
        assert np.all(masks.sum(axis=1) >= 1) and np.all(masks[:, NOOP] == 1)
        active = set(env.deciding) | set(env.planning)
        for i in range(env.n_agents):
            if i not in active:
                assert masks[i].sum() == 1
        _, done, _, _ = env.step([int(rng.choice(np.flatnonzero(m))) for m in masks])
        if done:
            break


def test_invalid_actions_are_counted_or_raise_under_strict():
    env = MineDispatchEnv(preset("simple", 1), EnvConfig(hours=0.5))
    env.reset(seed=0)
    masks = env.get_avail_actions()
    i, bad = next((i, int(np.flatnonzero(m == 0)[0])) for i, m in enumerate(masks) if (m == 0).any())
    actions = np.zeros(env.n_agents, dtype=int)
    actions[i] = bad
    _, _, _, info = env.step(actions)
    assert info["invalid_actions"] == 1 and env.invalid_actions == 1
    strict = MineDispatchEnv(preset("simple", 1), EnvConfig(hours=0.5, strict=True))
    strict.reset(seed=0)
    with pytest.raises(ValueError, match=rf"truck_{i}: action {bad} is masked out; legal actions are \["):
        strict.step(actions)
    with pytest.raises(ValueError, match="expected"):
        strict.step([0])


def test_same_seed_same_episode_and_another_seed_differs():
    def run(seed):
        env = MineDispatchEnv(preset("difficult", 2), EnvConfig(hours=1))
        env.reset(seed=seed)
        total, steps, _ = random_episode(env, np.random.default_rng(7))
        return total, steps, env.kpis().to_json(), env.get_obs_array().tobytes(), env.get_state().tobytes()

    assert run(5) == run(5)
    assert run(5)[2] != run(6)[2]


def test_a_dispatcher_through_the_env_matches_the_direct_simulation():
    mine = preset("moderate", 5)
    direct = simulate(mine, make_dispatcher("sptf"), SimConfig(hours=3, seed=2))
    env = MineDispatchEnv(mine, EnvConfig(hours=3, decision_window_s=0.0))
    env.reset(seed=2)
    policy = DispatcherPolicy(make_dispatcher("sptf"))
    policy.reset(env)
    while True:
        _, done, _, _ = env.step(policy.actions(env))
        if done:
            break
    assert env.invalid_actions == 0
    through_env = env.kpis()
    assert through_env.tons_delivered == direct.tons_delivered
    assert through_env.cycles == direct.cycles


def test_decision_window_makes_trucks_decide_together_and_plans_are_carried_out():
    mine = preset("moderate", 1)
    stats = {}
    for window in (0.0, 120.0):
        env = MineDispatchEnv(mine, EnvConfig(hours=2, decision_window_s=window, strict=True))
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        steps = deciders = planned = 0
        while True:
            masks = env.get_avail_actions()
            deciders += len(env.deciding) + len(env.planning)
            actions = []
            for m in masks:
                legal = np.flatnonzero(m)
                actions.append(int(rng.choice(legal[legal != NOOP])) if len(legal) > 1 else NOOP)
            planned += sum(1 for i in env.planning if actions[i] != NOOP)
            _, done, _, _ = env.step(actions)
            steps += 1
            if done:
                break
        stats[window] = (steps, deciders / steps, planned, env.kpis().tons_delivered)
    assert stats[0.0][2] == 0
    assert stats[120.0][2] > 0
    assert stats[120.0][1] > stats[0.0][1] * 1.3  # more trucks per decision step
    assert stats[120.0][0] < stats[0.0][0]  # so fewer steps
    assert stats[120.0][3] > 0


def test_observation_size_depends_on_the_mine_not_the_fleet():
    small = MineDispatchEnv(preset("moderate", 1).with_fleet_size(5), EnvConfig(hours=0.5))
    large = MineDispatchEnv(preset("moderate", 1).with_fleet_size(40), EnvConfig(hours=0.5))
    assert small.obs_size == large.obs_size
    assert small.state_size < large.state_size
    assert len(small.obs_feature_names()) == small.obs_size
    obs = large.get_obs_array()
    assert obs.shape == (40, large.obs_size)
    assert obs.min() >= -1.0 and obs.max() <= 1.0


def test_sensing_radius_hides_far_sites():
    mine = preset("difficult", 1)
    near = MineDispatchEnv(mine, EnvConfig(hours=0.5, sensing_radius_cells=3.0))
    far = MineDispatchEnv(mine, EnvConfig(hours=0.5, sensing_radius_cells=float("inf")))
    names = near.obs_feature_names()
    seen = [i for i, n in enumerate(names) if n.startswith("seen_")]
    assert (near.get_obs_array()[:, seen] == -1).sum() > 0
    assert (far.get_obs_array()[:, seen] == 1).all()


def test_grid_mode_env():
    env = MineDispatchEnv(preset("simple", 3), EnvConfig(hours=0.5, mode="grid", strict=True))
    assert env.n_actions == 5 and env.action_names()[0] == "stay"
    env.reset(seed=2)
    _, steps, _info = random_episode(env, np.random.default_rng(3), steps=400)
    assert steps > 50 and env.invalid_actions == 0


def test_bad_settings_name_the_field():
    with pytest.raises(ConfigError, match="decision_window_s"):
        EnvConfig(decision_window_s=-1)
    with pytest.raises(ConfigError, match="not an env setting"):
        parallel_env(mine="simple", windw=3)
    with pytest.raises(ConfigError, match="mode"):
        EnvConfig(mode="cells")


def test_truncation_at_the_step_cap():
    env = MineDispatchEnv(preset("simple", 1), EnvConfig(hours=8, episode_limit=5))
    env.reset(seed=0)
    for _ in range(4):
        _, done, truncated, info = env.step(np.zeros(env.n_agents, dtype=int))
        assert not truncated and not done
    _, done, truncated, info = env.step(np.zeros(env.n_agents, dtype=int))
    assert truncated and info["episode_limit"] and not done
    assert env.get_env_info()["episode_limit"] == 5


def test_wait_features_are_the_sptf_wait_estimate():
    from pitfleet.dispatch.heuristics import expected_wait_s
    from pitfleet.sim.view import SimView

    env = MineDispatchEnv(preset("moderate", 2).with_fleet_size(14), EnvConfig(hours=1.0,
                                                                             sensing_radius_cells=float("inf")))
    names = env.obs_feature_names()
    observer = env.observer
    rng = np.random.default_rng(3)
    checked = nonzero = 0
    for _ in range(120):
        obs = env.get_obs_array()
        view = SimView(env.engine)
        for i in env.deciding:
            truck = env.engine.trucks[i]
            times = observer.travel_times(truck)
            for s, site in enumerate(env.sites):
                if not np.isfinite(times[s]):
                    continue
                want = expected_wait_s(view, site, float(times[s]))
                scaled = 2 * min(want / observer.time_scale_s, 1.0) - 1 if np.isfinite(want) else 1.0
                assert obs[i, names.index(f"wait_{site}")] == pytest.approx(scaled, abs=1e-5), (site, want)
                checked += 1
                nonzero += want > 0
        masks = env.get_avail_actions()
        _, done, _, _ = env.step([int(rng.choice(np.flatnonzero(m))) for m in masks])
        if done:
            break
    assert checked > 100 and nonzero > 10


def test_suggested_actions_are_the_dispatchers_choices():
    mine = preset("simple", 3)
    plain = MineDispatchEnv(mine, EnvConfig(hours=0.5))
    guided = MineDispatchEnv(mine, EnvConfig(hours=0.5), suggest=make_dispatcher("shortest_queue"))
    assert guided.obs_size == plain.obs_size + guided.n_actions - 1
    names = guided.obs_feature_names()
    assert len(names) == guided.obs_size and names[-1].startswith("suggest_")
    teacher = DispatcherPolicy(make_dispatcher("shortest_queue"))
    teacher.reset(guided)
    suggested = 0
    while True:
        obs = guided.get_obs_array()
        hint = obs[:, plain.obs_size:]
        assert np.array_equal(obs[:, :plain.obs_size], plain.get_obs_array())
        actions = teacher.actions(guided)
        for i in range(guided.n_agents):
            if i in guided.deciding and actions[i] != NOOP:
                assert hint[i, actions[i] - 1] == 1.0 and (hint[i] == 1.0).sum() == 1
                suggested += 1
            else:
                assert (hint[i] == -1.0).all()
        _, done, _, _ = guided.step(actions)
        plain.step(actions)
        if done:
            break
    assert suggested > 10


def test_without_the_wait_action_free_trucks_must_go_somewhere():
    env = MineDispatchEnv(preset("simple", 4), EnvConfig(hours=0.5, wait_action=False))
    rng = np.random.default_rng(1)
    deciding_rows = 0
    while True:
        masks = env.get_avail_actions()
        assert masks.any(axis=1).all()
        for i in env.deciding:
            if masks[i, 1:].any():
                assert masks[i, NOOP] == 0
                deciding_rows += 1
        for i in env.planning:
            assert masks[i, NOOP] == 1  # "ask me when free" stays
        _, done, _, info = env.step([int(rng.choice(np.flatnonzero(m))) for m in masks])
        assert info["invalid_actions"] == 0
        if done:
            break
    assert deciding_rows > 10
    env.reset(0)
    while not env.deciding:
        env.step([NOOP] * env.n_agents)
    _, _, _, info = env.step([NOOP] * env.n_agents)
    assert info["invalid_actions"] >= 1
    strict = MineDispatchEnv(preset("simple", 4), EnvConfig(hours=0.5, wait_action=False, strict=True))
    with pytest.raises(ValueError, match="wait_action"):
        strict.step([NOOP] * strict.n_agents)


def test_a_masked_site_action_without_the_wait_action_counts_once():
    env = MineDispatchEnv(preset("simple", 4), EnvConfig(hours=0.5, wait_action=False))
    masks = env.get_avail_actions()
    i = next(i for i in env.deciding if (masks[i, 1:] == 0).any())
    bad = 1 + int(np.flatnonzero(masks[i, 1:] == 0)[0])  # a site action the mask forbids
    actions = [int(np.flatnonzero(m)[-1]) for m in masks]
    actions[i] = bad
    _, _, _, info = env.step(actions)
    assert info["invalid_actions"] == 1
