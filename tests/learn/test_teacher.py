"""The prior's teacher (``LearnConfig.prior_teacher``): an env labels the deciding trucks' steps with a
dispatcher's choices beside the observation, the replay keeps the labels, and the margin loss pulls towards them
instead of the prior's own choice."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from pitfleet.dispatch import make_dispatcher
from pitfleet.env import MineDispatchEnv
from pitfleet.env.adapter import DispatcherPolicy
from pitfleet.errors import ConfigError
from pitfleet.learn import EpisodeBuffer, LearnConfig, Learner, masked_argmax, train
from pitfleet.learn.runner import Runner
from pitfleet.mine import preset

PRIOR = LearnConfig(prior="sptf", prior_beta=1.0, prior_margin=1.0, hidden=16, site_head_width=8, mixer_embed=8, seed=5,
                    hypernet_embed=16)


def test_the_teachers_labels_are_its_choices_for_the_deciding_trucks_and_leave_the_shift_alone():
    mine = preset("moderate", 7)
    settings = PRIOR.env_config(hours=0.5)
    taught = MineDispatchEnv(mine, settings, teacher=make_dispatcher("sptf"))
    plain = MineDispatchEnv(mine, settings)
    sptf = DispatcherPolicy(make_dispatcher("sptf"))
    for env in (taught, plain):
        env.reset(4)
    sptf.reset(taught)
    labelled = 0
    while True:
        labels = taught.teacher_actions()
        theirs = sptf.actions(taught)
        choice = [i for i in taught.deciding if taught.get_avail_actions()[i].sum() > 1]
        np.testing.assert_array_equal(labels[choice], theirs[choice])
        others = np.setdiff1d(np.arange(taught.n_agents), choice)
        assert (labels[others] == -1).all()
        labelled += len(choice)
        np.testing.assert_array_equal(taught.get_obs_array(), plain.get_obs_array())  # never in the observation
        step_a, step_b = taught.step(theirs), plain.step(theirs)
        assert step_a[:3] == step_b[:3]  # the teacher takes nothing from the shift's random streams
        if step_a[1] or step_a[2]:
            break
    assert labelled > 20 and plain.teacher_actions().tolist() == [-1] * plain.n_agents


def test_a_teacher_fraction_labels_some_steps_the_same_way_for_the_same_seed():
    mine = preset("moderate", 7)
    settings = PRIOR.env_config(hours=0.5)

    def labelled_steps(seed: int, fraction: float) -> list[int]:
        env = MineDispatchEnv(mine, settings, teacher=make_dispatcher("sptf"), teacher_fraction=fraction)
        env.reset(seed)
        steps, done, t = [], False, 0
        while not done:
            if (env.teacher_actions() >= 0).any():
                steps.append(t)
            _, terminated, truncated, _ = env.step(env.get_avail_actions().argmax(-1))  # the first legal action
            done, t = terminated or truncated, t + 1
        return steps

    some, every = labelled_steps(2, 0.3), labelled_steps(2, 1.0)
    assert some == labelled_steps(2, 0.3) and set(some) < set(every)
    assert 0.1 < len(some) / len(every) < 0.6
    with pytest.raises(ConfigError, match="teacher_fraction"):
        MineDispatchEnv(mine, settings, teacher=make_dispatcher("sptf"), teacher_fraction=0.0)


def test_the_replay_keeps_the_labels_and_the_margin_pulls_towards_the_teacher():
    mine = preset("simple", 1)
    # random labels follow no feature of the actions, so only a head with an output per action can fit them:
    # what is tested here is the margin loss, not what a head can represent
    cfg = replace(PRIOR, action_head="per_action")
    env = MineDispatchEnv(mine, cfg.env_config(hours=0.3), teacher=make_dispatcher("random"))
    learner = Learner(cfg, env.spec, torch.device("cpu"))
    runner = Runner(cfg, learner.agent, lambda s, t: env, torch.device("cpu"))
    episode = runner.run([0], [None], 1.0, np.random.default_rng(0))[0].episode
    assert episode.teacher is not None and episode.teacher.shape == episode.actions.shape
    assert (episode.teacher >= 0).sum() > 10
    buffer = EpisodeBuffer(64, len(episode.actions), env.n_agents, env.obs_size, env.state_size, env.n_actions,
                           np.random.default_rng(0))
    buffer.insert(episode)
    whole = buffer.sample(1)
    np.testing.assert_array_equal(whole["teacher"][0], episode.teacher)
    windows = buffer.sample(3, window=8, burn_in=2)
    assert windows["teacher"].shape == windows["actions"].shape
    restored = EpisodeBuffer(64, len(episode.actions), env.n_agents, env.obs_size, env.state_size, env.n_actions,
                             np.random.default_rng(0))
    restored.load_state_dict(buffer.state_dict())
    np.testing.assert_array_equal(restored.teacher, buffer.teacher)

    obs, actions = torch.as_tensor(whole["obs"]), torch.as_tensor(whole["actions"])
    teacher = torch.as_tensor(whole["teacher"])
    avail = torch.as_tensor(whole["avail"])[:, :-1]
    with torch.no_grad():
        _, prior, _ = learner.q_parts(learner.agent, obs, actions)
    differs = (teacher >= 0) & (teacher != masked_argmax(prior[:, :-1], avail))
    assert differs.sum() > 5  # random disagrees with sptf often: those are the steps the teacher changes
    before = _teacher_share(learner, obs, actions, teacher, avail, differs)
    without = {k: v for k, v in whole.items() if k != "teacher"}
    untaught = Learner(cfg, env.spec, torch.device("cpu"))
    untaught.load_state_dict(learner.state_dict())
    stats = learner.update(whole, env_steps=0)
    assert stats["taught"] == float((teacher >= 0).sum()) and "taught" not in untaught.update(without)
    for _ in range(150):
        learner.update(whole, env_steps=0)
        untaught.update(without, env_steps=0)
    after = _teacher_share(learner, obs, actions, teacher, avail, differs)
    after_untaught = _teacher_share(untaught, obs, actions, teacher, avail, differs)
    assert before == 0 and after > 0.25 and after_untaught < 0.1


def _teacher_share(learner, obs, actions, teacher, avail, where) -> float:
    """The share of ``where`` steps at which the greedy action is the teacher's."""
    with torch.no_grad():
        q = learner.q_values(learner.agent, obs, actions)[:, :-1]
    return float((masked_argmax(q, avail) == teacher)[where].float().mean())


def test_teacher_settings_are_checked(tmp_path):
    with pytest.raises(ConfigError, match="prior_teacher"):
        replace(LearnConfig(prior="none"), prior_teacher="rollout")
    with pytest.raises(ConfigError, match="prior_teacher"):
        replace(PRIOR, prior_margin=0.0, prior_teacher="rollout")
    with pytest.raises(ConfigError, match="prior_teacher_fraction"):
        replace(PRIOR, prior_teacher_fraction=1.5)
    with pytest.raises(ConfigError, match="make_teacher"):
        train(replace(PRIOR, prior_teacher="sptf", steps=10), {1: preset("simple", 1)}, tmp_path / "r",
              train_sets=[1], progress=False, log=lambda _: None)
