"""The env as code that is not ours uses it: Gymnasium seeding, numbers-only info, a realistic step cap, the
learners' settings by name, several test sets, and the PyMARL adapter played the way PyMARL's runner plays."""

import numbers

import gymnasium
import numpy as np
import pytest

from pitfleet.env import AUTO, NOOP, EnvConfig, MineDispatchEnv, parallel_env, step_bound
from pitfleet.env.pymarl import PyMARLEnv
from pitfleet.errors import ConfigError, MineError
from pitfleet.learn.config import LearnConfig
from pitfleet.mine import preset
from pitfleet.sim.shift import make_engine
from pitfleet.sim.state import SimConfig


def spawns(env: MineDispatchEnv) -> list:
    return [truck.cell for truck in env.engine.trucks]


def assert_numbers(info: dict) -> None:
    for key, value in info.items():
        assert isinstance(value, numbers.Number), f"info[{key!r}] is a {type(value).__name__}"


def play(env: MineDispatchEnv, rng: np.random.Generator) -> list[dict]:
    infos = []
    while True:
        masks = env.get_avail_actions()
        _, terminated, truncated, info = env.step([int(rng.choice(np.flatnonzero(m))) for m in masks])
        infos.append(info)
        if terminated or truncated:
            return infos


# --- seeding -----------------------------------------------------------------------------------------------
def test_unseeded_resets_play_new_shifts_and_a_seed_replays_one():
    mine = preset("moderate", 2)
    env = MineDispatchEnv(mine, EnvConfig(hours=0.5))
    runs = []
    for _ in range(3):
        env.reset()
        runs.append((env.shift_seed, spawns(env)))
    assert len({seed for seed, _ in runs}) == 3 and runs[0][1] != runs[1][1] != runs[2][1]
    # reset(seed=s) plays shift s exactly as before (the simulator's seed s) ...
    env.reset(seed=4)
    direct = make_engine(mine, SimConfig(hours=0.5, seed=4), env.router)
    assert env.shift_seed == 4 and spawns(env) == [truck.cell for truck in direct.trucks]
    # ... and re-seeds the generator: the unseeded resets after it repeat
    after = [(env.reset(), env.shift_seed)[1] for _ in range(2)]
    env.reset(seed=4)
    assert [(env.reset(), env.shift_seed)[1] for _ in range(2)] == after
    # a new env starts as if reset(seed=0) had been called: two envs agree
    other = MineDispatchEnv(mine, EnvConfig(hours=0.5))
    fresh = MineDispatchEnv(mine, EnvConfig(hours=0.5))
    other.reset()
    fresh.reset()
    assert spawns(other) == spawns(fresh) == runs[0][1]


def test_parallel_env_unseeded_resets_differ_and_a_seed_reproduces():
    env = parallel_env(mine="moderate", test_set=3, hours=0.5)
    first = [env.reset()[0]["truck_0"]["observation"].tobytes() for _ in range(3)]
    assert len(set(first)) == 3
    a = env.reset(seed=9)[0]
    b = parallel_env(mine="moderate", test_set=3, hours=0.5).reset(seed=9)[0]
    assert all(np.array_equal(a[k]["observation"], b[k]["observation"]) for k in a)


# --- info --------------------------------------------------------------------------------------------------
def test_info_is_numbers_only_on_every_face_and_dt_adds_up_to_the_shift():
    env = MineDispatchEnv(preset("simple", 2), EnvConfig(hours=0.5))
    env.reset(seed=1)
    start = env.engine.now
    infos = play(env, np.random.default_rng(0))
    for info in infos:
        assert_numbers(info)
        assert set(info) == {"episode_limit", "invalid_actions", "tons", "dt_s"} and info["dt_s"] >= 0
    assert sum(info["dt_s"] for info in infos) == pytest.approx(env.engine.now - start)
    assert sum(info["tons"] for info in infos) == pytest.approx(env.kpis().tons_delivered)

    gym = gymnasium.make("pitfleet/MineDispatch-v0", mine="simple", test_set=1, hours=0.3)
    _, info = gym.reset(seed=0)
    assert_numbers(info)
    while True:
        _, _, terminated, truncated, info = gym.step(gym.action_space.sample())
        assert_numbers(info)
        if terminated or truncated:
            break
    assert gym.unwrapped.kpis().tons_delivered >= 0

    par = parallel_env(mine="simple", test_set=1, hours=0.3)
    par.reset(seed=0)
    while par.agents:
        _, _, _, _, infos = par.step({agent: NOOP for agent in par.agents})
        for info in infos.values():
            assert_numbers(info)
    assert par.kpis().tons_delivered >= 0


# --- the step cap ------------------------------------------------------------------------------------------
def test_the_automatic_step_cap_is_realistic_and_truncates():
    mine = preset("moderate", 1)
    env = MineDispatchEnv(mine, EnvConfig.preset("learner"))
    assert env.config.episode_limit == AUTO
    limit = env.get_env_info()["episode_limit"]
    assert isinstance(env.episode_limit, int) and limit == env.episode_limit
    assert limit == step_bound(mine, EnvConfig.preset("learner"))
    assert 50 <= limit < 600  # a 2-hour shift is 100-130 steps; the worst case was 3,601
    assert MineDispatchEnv(mine, EnvConfig.preset("learner", episode_limit=None)).episode_limit == 3601
    for seed in range(2):
        env.reset(seed=seed)
        assert len(play(env, np.random.default_rng(seed))) < limit
    # a fleet that always holds (the wait action on) makes many more steps: cut at the cap, not terminated
    holding = MineDispatchEnv(preset("simple", 1), EnvConfig(hours=2))
    holding.reset(seed=0)
    cap, steps = holding.episode_limit, 0
    while True:
        _, terminated, truncated, info = holding.step(np.zeros(holding.n_agents, dtype=int))
        steps += 1
        if terminated or truncated:
            break
    assert truncated and not terminated and info["episode_limit"] and steps == cap


def test_step_cap_setting_is_checked():
    for bad in ("bogus", 0, True, 2.5):
        with pytest.raises(ConfigError, match="episode_limit"):
            EnvConfig(episode_limit=bad)


# --- the learners' settings --------------------------------------------------------------------------------
def test_learner_preset_is_what_learn_trains_with():
    assert LearnConfig().env_config() == EnvConfig.preset("learner")
    learner = EnvConfig.preset("learner")
    assert (learner.hours, learner.wait_action, learner.sensing_radius_cells,
            learner.penalty_per_wait_min) == (2.0, False, float("inf"), 0.05)
    cfg = LearnConfig(hours=1.0, episode_limit=300, wait_action=True, penalty_per_wait_min=0.0)
    built = cfg.env_config(hours=8.0)
    assert (built.hours, built.episode_limit, built.wait_action, built.penalty_per_wait_min) == (8.0, 300, True, 0.0)
    assert cfg.env_config(episode_limit=None).episode_limit is None
    with pytest.raises(ConfigError, match="preset: no env preset 'nope'"):
        EnvConfig.preset("nope")
    with pytest.raises(ConfigError, match="hourz: not an env setting"):
        EnvConfig.preset("learner", hourz=2)
    assert parallel_env(mine="simple", test_set=1, preset="learner", hours=0.5).core.config.wait_action is False


# --- several test sets -------------------------------------------------------------------------------------
def test_several_test_sets_drawn_per_episode_from_the_generator():
    env = parallel_env(mine="moderate", test_sets=[1, 2, 3], hours=0.3)
    core = env.core
    names = set()
    for _ in range(8):
        env.reset()
        names.add(core.mine.name)
        assert core.mine is core.mines[core.mine_index]
    assert len(names) >= 2
    env.reset(seed=5)
    picked, cells = core.mine_index, spawns(core)
    env.reset()
    env.reset(seed=5)
    assert (core.mine_index, spawns(core)) == (picked, cells)
    play(core, np.random.default_rng(0))  # a whole episode on the drawn mine
    with pytest.raises(ConfigError, match="test_sets: give test_set"):
        parallel_env(mine="moderate", test_set=1, test_sets=[2])
    with pytest.raises(ConfigError, match="test_sets: must be a non-empty list"):
        parallel_env(mine="moderate", test_sets=[])
    with pytest.raises(ConfigError, match=r"mine: .*one layout"):
        MineDispatchEnv([preset("simple", 1), preset("moderate", 1)])


# --- PyMARL ------------------------------------------------------------------------------------------------
def pymarl_episode(env: PyMARLEnv, rng: np.random.Generator, stats: dict) -> int:
    """One episode as PyMARL's episode runner plays it; returns its length."""
    info = env.get_env_info()
    limit = info["episode_limit"]
    obs_buf = np.zeros((limit + 1, info["n_agents"], info["obs_shape"]), dtype=np.float32)
    state_buf = np.zeros((limit + 1, info["state_shape"]), dtype=np.float32)
    avail_buf = np.zeros((limit + 1, info["n_agents"], info["n_actions"]), dtype=np.int64)
    filled = np.zeros((limit + 1,), dtype=bool)
    env.reset()
    t, terminated = 0, False
    while not terminated:
        obs_buf[t], state_buf[t], avail_buf[t] = env.get_obs(), env.get_state(), env.get_avail_actions()
        actions = [int(rng.choice(np.flatnonzero(np.asarray(a)))) for a in env.get_avail_actions()]
        reward, terminated, env_info = env.step(actions)
        assert isinstance(reward, float) and isinstance(terminated, bool)
        filled[t] = terminated != env_info.get("episode_limit", False)  # what PyMARL stores as "terminated"
        for key in set(stats) | set(env_info):  # the runner adds every info value up
            stats[key] = stats.get(key, 0) + env_info.get(key, 0)
        t += 1
    obs_buf[t], state_buf[t], avail_buf[t] = env.get_obs(), env.get_state(), env.get_avail_actions()
    assert t <= limit
    return t


def test_pymarl_env_plays_episodes_as_pymarls_runner_does():
    env = PyMARLEnv(mine="moderate", test_set=1, preset="learner", hours=1.0, seed=3)
    assert isinstance(env.episode_limit, int) and isinstance(env.n_agents, int)
    assert env.get_env_info() == {"state_shape": env.get_state_size(), "obs_shape": env.get_obs_size(),
                                  "n_actions": env.get_total_actions(), "n_agents": env.n_agents,
                                  "episode_limit": env.episode_limit}
    assert len(env.get_avail_agent_actions(0)) == env.get_total_actions()
    assert env.get_obs_agent(0).shape == (env.get_obs_size(),)
    stats: dict = {}
    rng = np.random.default_rng(0)
    lengths = [pymarl_episode(env, rng, stats) for _ in range(3)]
    assert all(10 < n < env.episode_limit for n in lengths)
    assert stats["episode_limit"] == 0 and stats["tons"] > 0 and stats["dt_s"] == pytest.approx(3 * 3600, rel=0.01)
    assert env.kpis().tons_delivered > 0 and env.get_stats() == {}
    env.render()
    env.save_replay()
    env.close()


def test_pymarl_env_seeding_and_the_step_cap():
    a = PyMARLEnv(mine="simple", test_set=2, hours=0.5, seed=7)
    a.reset()
    first = spawns(a.core)
    assert a.core.shift_seed == 7 and a.seed() == 7
    a.reset()
    assert spawns(a.core) != first  # an unseeded reset plays the next shift
    b = PyMARLEnv(mine="simple", test_set=2, hours=0.5, seed=7)
    b.reset()
    assert spawns(b.core) == first  # the same seed, the same shifts
    a.seed(7)
    a.reset()
    assert spawns(a.core) == first
    capped = PyMARLEnv(mine="simple", test_set=1, hours=8, episode_limit=5)
    assert capped.get_env_info()["episode_limit"] == 5
    capped.reset()
    for _ in range(4):
        assert capped.step([NOOP] * capped.n_agents)[1] is False
    _, terminated, info = capped.step([NOOP] * capped.n_agents)
    assert terminated and info["episode_limit"] is True  # PyMARL's runner bootstraps a capped episode
    several = PyMARLEnv(mine="moderate", test_sets=[1, 4], hours=0.3, seed=0)
    seen = set()
    for _ in range(6):
        several.reset()
        seen.add(several.test_set)
    assert seen == {1, 4}


def test_pymarl_env_arguments_are_checked():
    with pytest.raises(ConfigError, match=r"^map_name: not an argument of PyMARLEnv; accepted are mine, test_set, "
                                          r"test_sets, trucks, seed, preset, hours, "):
        PyMARLEnv(map_name="3m")
    with pytest.raises(ConfigError, match="episode_limit: PyMARL sizes its replay"):
        PyMARLEnv(mine="simple", episode_limit=None)
    with pytest.raises(ConfigError, match="seed: must be a whole number"):
        PyMARLEnv(mine="simple", hours=0.3, seed=-1)
    with pytest.raises(MineError):
        PyMARLEnv(mine="simple", test_set=99)
    assert PyMARLEnv(mine="simple", test_set=1, trucks=3, hours=0.3).n_agents == 3
