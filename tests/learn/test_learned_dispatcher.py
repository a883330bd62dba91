"""A trained policy as a dispatcher (``LearnedDispatcher``): in ``simulate`` it plays the env's shift step for step,
so an untrained residual-``sptf`` checkpoint is ``sptf`` and a trained one delivers what ``pitfleet evaluate``
measures."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest
import torch

from pitfleet.dispatch import make_dispatcher
from pitfleet.env import MineDispatchEnv
from pitfleet.learn import LearnedPolicy, Learner
from pitfleet.learn.checkpoint import CheckpointError
from pitfleet.learn.dispatcher import LearnedDispatcher
from pitfleet.mine import preset
from pitfleet.sim.shift import simulate
from pitfleet.sim.state import SimConfig

from .test_prior import PRIOR, untrained_policy


def perturbed(policy: LearnedPolicy, seed: int = 0, scale: float = 0.5) -> LearnedPolicy:
    """The policy with seeded noise on every weight: it departs from ``sptf`` and its GRU state matters."""
    gen = torch.Generator().manual_seed(seed)
    state = {k: v + scale * torch.randn(v.shape, generator=gen) if v.is_floating_point() else v
             for k, v in policy.agent.state_dict().items()}
    data: dict[str, Any] = {"config": policy.cfg.to_dict(), "env_config": policy.env_settings,
                            "spec": policy.spec.to_dict(), "learner": {"agent": state}}
    return LearnedPolicy(data, "perturbed")


@pytest.mark.parametrize("algo", ["qmix", "qmix_gmm"])
def test_an_untrained_prior_checkpoint_dispatches_exactly_as_sptf(algo):
    """The key check: through the adapter, the residual prior's greedy action is ``sptf``'s at every decision,
    so the whole shift is ``sptf``'s (tons, loads, every KPI)."""
    mine = preset("moderate", 7).with_fleet_size(6)
    adapter = LearnedDispatcher(untrained_policy(replace(PRIOR, algo=algo), mine, 0.0), mine)
    config = adapter.sim_config(hours=1.0, seed=3)
    ours = simulate(mine, adapter, config)
    theirs = simulate(mine, make_dispatcher("sptf"), config)
    assert ours.tons_delivered == theirs.tons_delivered > 0
    assert ours.to_dict() | {"policy": ""} == theirs.to_dict() | {"policy": ""}


@pytest.mark.parametrize("agent", ["gru", "mlp"])
def test_a_trained_checkpoint_in_simulate_delivers_what_evaluate_measures(agent):
    """Decision window 0: ``simulate`` with the adapter and the env's own episode (``pitfleet evaluate``'s path)
    are the same shift step for step, so the tons are exactly equal (the GRU state of every truck advances at
    each decision, as at each env step)."""
    mine = preset("moderate", 7).with_fleet_size(5)
    policy = perturbed(untrained_policy(replace(PRIOR, agent=agent), mine, 0.0))
    differs = False
    for seed in (0, 3):
        evaluated = policy.run_episode(policy.make_env(mine, hours=0.5), seed)
        adapter = LearnedDispatcher(policy, mine)
        simulated = simulate(mine, adapter, adapter.sim_config(hours=0.5, seed=seed))
        sptf = simulate(mine, make_dispatcher("sptf"), SimConfig(hours=0.5, seed=seed))
        assert simulated.tons_delivered == evaluated.tons_delivered > 0
        assert simulated.to_dict() | {"policy": ""} == evaluated.to_dict() | {"policy": ""}
        differs |= simulated.tons_delivered != sptf.tons_delivered
    assert differs  # the noise made a policy of its own, not sptf


def test_the_adapter_builds_the_envs_observations_and_masks():
    """At every env step of a shift, the adapter's inputs from the env's engine are the env's own."""
    mine = preset("difficult", 7)
    policy = untrained_policy(PRIOR, mine, 0.0)
    adapter = LearnedDispatcher(policy, mine)
    env = policy.make_env(mine, hours=0.3)
    env.reset(1)
    rng = np.random.default_rng(0)
    steps = 0
    while True:
        obs, masks = adapter.inputs(env.view, env.deciding)
        np.testing.assert_array_equal(obs, env.get_obs_array())
        np.testing.assert_array_equal(masks, env.get_avail_actions())
        steps += 1
        actions = np.where(masks > 0, rng.random(masks.shape), -1.0).argmax(axis=1)  # random legal actions
        _, terminated, truncated, _ = env.step(actions)
        if terminated or truncated or steps >= 30:
            break
    assert steps > 10


def test_a_mine_of_another_shape_is_refused():
    mine = preset("moderate", 7)
    policy = untrained_policy(PRIOR, mine, 0.0)
    with pytest.raises(CheckpointError, match="does not fit mine"):
        LearnedDispatcher(policy, preset("difficult", 7))


def test_agent_ids_need_the_trained_fleet_size():
    mine = preset("moderate", 7).with_fleet_size(4)
    cfg = replace(PRIOR, agent_id=True)
    policy = untrained_policy(cfg, mine, 0.0)
    adapter = LearnedDispatcher(policy, mine)
    other = mine.with_fleet_size(5)
    with pytest.raises(Exception, match="reads agent ids of 4 trucks; the fleet has 5"):
        simulate(other, adapter, adapter.sim_config(hours=0.2, seed=0))
    assert simulate(mine, adapter, adapter.sim_config(hours=0.2, seed=0)).tons_delivered >= 0



class OneTruckAtATime:
    """Asks the adapter for each deciding truck in its own call, as the service's requests do."""

    def __init__(self, adapter: LearnedDispatcher) -> None:
        self.adapter, self.name = adapter, adapter.name

    def reset(self, rng: np.random.Generator) -> None:
        self.adapter.reset(rng)

    def decide(self, view, trucks):
        return {i: self.adapter.decide(view, [i])[i] for i in trucks}


def test_one_request_per_truck_replays_the_moments_step():
    """``per_truck_requests``: requests for other trucks at the same shift time redo the moment's one env step
    with all of them deciding, so a GRU policy asked truck by truck still plays the env's shift exactly."""
    mine = preset("moderate", 7).with_fleet_size(5)
    policy = perturbed(untrained_policy(PRIOR, mine, 0.0), seed=1)
    evaluated = policy.run_episode(policy.make_env(mine, hours=0.5), 3)
    adapter = LearnedDispatcher(policy, mine, per_truck_requests=True)
    split = simulate(mine, OneTruckAtATime(adapter), adapter.sim_config(hours=0.5, seed=3))
    assert split.to_dict() | {"policy": ""} == evaluated.to_dict() | {"policy": ""}


def test_a_checkpoint_reading_suggestions_gets_them_from_its_suggester():
    """A policy trained with ``suggest`` (a dispatcher's choice in its observation): the adapter appends the
    suggester's one-hot as the env does, so the shift is again the env's."""
    mine = preset("moderate", 7).with_fleet_size(5)
    settings = PRIOR.env_config(decision_window_s=0.0)
    env = MineDispatchEnv(mine, settings, suggest=make_dispatcher("sptf"))
    learner = Learner(PRIOR, env.spec, torch.device("cpu"))
    env_config = {"decision_window_s": 0.0, "hours": 1.0, "sensing_radius_cells": PRIOR.sensing_radius_cells,
                  "wait_action": PRIOR.wait_action, "suggest": "sptf", "prior_features": settings.prior_features,
                  "prior_scale_s": settings.prior_scale_s}
    policy = perturbed(LearnedPolicy({"config": PRIOR.to_dict(), "learner": learner.state_dict(),
                                      "env_config": env_config, "spec": env.spec.to_dict()}, "suggest"), seed=2)
    evaluated = policy.run_episode(policy.make_env(mine, hours=0.5, suggester=make_dispatcher("sptf")), 3)
    with pytest.raises(CheckpointError, match="reads 'sptf' suggestions"):
        LearnedDispatcher(policy, mine)
    adapter = LearnedDispatcher(policy, mine, make_dispatcher("sptf"))
    simulated = simulate(mine, adapter, adapter.sim_config(hours=0.5, seed=3))
    assert simulated.to_dict() | {"policy": ""} == evaluated.to_dict() | {"policy": ""}
