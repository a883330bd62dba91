"""Evaluating a policy object from Python: a dispatcher object or an outside learner's env policy."""

from __future__ import annotations

import numpy as np
import pytest

from pitfleet.dispatch import make_dispatcher
from pitfleet.env import EnvConfig
from pitfleet.errors import PitfleetError
from pitfleet.experiments import EvalTask, evaluate_policy, run_task


def test_a_dispatcher_object_gives_the_rows_of_its_name() -> None:
    rows = evaluate_policy(make_dispatcher("sptf"), ["simple"], [7], [0, 1], hours=0.5, name="sptf")
    by_name = [run_task(EvalTask("sptf", "simple", 7, seed, 0.5, None)) for seed in (0, 1)]
    assert rows == by_name


class FirstLegalAction:
    """An outside learner's policy: the lowest-numbered legal dispatch action, else NOOP."""

    name = "first_legal"

    def reset(self, n_agents: int) -> None:
        self.n_agents = n_agents

    def act(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        assert obs.shape[0] == masks.shape[0] == self.n_agents
        legal = masks.astype(bool).copy()
        legal[:, 0] &= ~legal[:, 1:].any(axis=1)  # NOOP only when nothing else is legal
        return legal.argmax(axis=1)


def test_an_env_policy_object_runs_whole_shifts_through_the_env() -> None:
    rows = evaluate_policy(FirstLegalAction(), ["simple"], [7, 8], [0], hours=0.5)
    assert [(r["policy"], r["test_set"], r["seed"]) for r in rows] == [("first_legal", 7, 0), ("first_legal", 8, 0)]
    assert all(r["hours"] == 0.5 and r["tons_delivered"] > 0 for r in rows)
    again = evaluate_policy(FirstLegalAction(), ["simple"], [7, 8], [0], hours=0.5)
    assert again == rows  # same seed, same shifts


class CountingPolicy(FirstLegalAction):
    def reset(self, n_agents: int) -> None:
        super().reset(n_agents)
        self.steps = 0

    def act(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        self.steps += 1
        return super().act(obs, masks)


def test_an_env_policy_runs_with_the_env_config_it_is_given() -> None:
    default, given = CountingPolicy(), CountingPolicy()
    evaluate_policy(default, ["simple"], [7], [0], hours=0.5)
    assert EnvConfig.preset("learner").decision_window_s > 0
    rows = evaluate_policy(given, ["simple"], [7], [0], hours=0.5,
                           env_config=EnvConfig.preset("learner", decision_window_s=0.0, hours=3.0))
    assert rows[0]["hours"] == 0.5  # the shift length always comes from the run
    assert given.steps != default.steps  # the window of the given settings, not the preset's


def test_something_that_is_not_a_policy_is_one_line() -> None:
    with pytest.raises(PitfleetError, match=r"^policy: int is not a policy; give a dispatcher name"):
        evaluate_policy(3, ["simple"], [7], [0], hours=0.5)
