"""Shift traces (``pitfleet.learn.traces``): what a trace file may hold, and what a trace is named by."""

import json
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from pitfleet.dispatch import AdaptiveRouting, make_dispatcher
from pitfleet.env import EnvConfig, MineDispatchEnv
from pitfleet.learn import LearnConfig, Learner
from pitfleet.learn.runner import Runner
from pitfleet.learn.traces import TRACE_FORMAT, ShiftTrace, TraceStore, source_digest, trace_name
from pitfleet.mine import preset
from pitfleet.sim.state import Decision


def trace_text(actions: object, calls: object, name: str = "n") -> str:
    return json.dumps({"format": TRACE_FORMAT, "name": name, "actions": actions, "calls": calls})


GOOD_CALL = [[0, 2], [[0, "A", 0, None], [2, None, 0, None]]]


def test_a_well_formed_trace_reads_back():
    trace = ShiftTrace.from_json(trace_text([[1, 0, 3]], [GOOD_CALL]), "n")
    assert trace is not None and trace.actions.tolist() == [[1, 0, 3]]
    assert trace.calls == [((0, 2), {0: Decision("A", 0, None), 2: Decision(None, 0, None)})]


@pytest.mark.parametrize("text", [
    trace_text([[10**30]], []),  # an action past any integer type
    trace_text([[1]], []).replace("[[1]]", "[[Infinity]]"),
    trace_text([[1]], []).replace("[[1]]", "[" * 100_000 + "]" * 100_000),  # nesting past the JSON parser's depth
    trace_text([[1]], [[[0, 2], [[5, "A", 0, None]]]]),  # truck 5 not asked
    trace_text([[1]], [[[0, 2], [[-1, "A", 0, None]]]]),  # a negative truck (it would index the last one)
    trace_text([[1]], [[[0, 2], [[0, "A", 0, None], [0, "B", 0, None]]]]),  # two answers for one truck
    trace_text([[1.5]], []),  # an action that is not a whole number
])
def test_a_hand_edited_trace_out_of_bounds_is_not_a_trace(text):
    assert ShiftTrace.from_json(text, "n") is None


def test_a_trace_store_reads_a_broken_file_as_missing(tmp_path):
    store = TraceStore(tmp_path)
    store["n"] = ShiftTrace(np.zeros((1, 3), dtype=np.int16), [])
    for text in (trace_text([[10**30]], []), trace_text([[1]], [[[0], [[7, "A", 0, None]]]])):
        (tmp_path / "n.json").write_text(text)
        assert "n" not in TraceStore(tmp_path) and TraceStore(tmp_path).get("n") is None


class Pinned:
    """``auction``, with every empty truck sent to ``loader`` where it may go: a wrapper of a dispatcher."""

    name = "pinned"

    def __init__(self, loader: str) -> None:
        self.inner = make_dispatcher("auction")
        self.loader = loader

    def reset(self, rng: np.random.Generator) -> None:
        self.inner.reset(rng)

    def decide(self, view, trucks):
        out = self.inner.decide(view, trucks)
        return {i: Decision(self.loader, 0) if not view.truck(i).loaded and self.loader in view.legal_sites(i)
                else d for i, d in out.items()}


class CalmRouting(AdaptiveRouting):
    """``adaptive_routing`` with another class-level setting (and its name)."""

    opposing_penalty_s = 0.0


@dataclass(frozen=True)
class Weights:
    travel: float


class Weighted:
    """A dispatcher whose settings are a nested object and a dict."""

    name = "weighted"

    def __init__(self, travel: float, per_site: dict[str, float]) -> None:
        self.weights, self.per_site = Weights(travel), per_site

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def decide(self, view, trucks):
        return {}


def name_with(suggest) -> str:
    return trace_name(MineDispatchEnv(preset("simple", 7), EnvConfig(hours=0.3), suggest=suggest), 0)


def test_a_trace_name_tells_dispatchers_of_one_name_or_wrapping_one_dispatcher_apart():
    names = [name_with(make_dispatcher("auction")), name_with(Pinned("A")), name_with(Pinned("B")),
             name_with(make_dispatcher("adaptive_routing")), name_with(CalmRouting()),
             name_with(Weighted(1.0, {"A": 1.0})), name_with(Weighted(2.0, {"A": 1.0})),
             name_with(Weighted(1.0, {"A": 2.0}))]
    assert len(set(names)) == len(names)
    assert name_with(Weighted(1.0, {"A": 1.0})) == name_with(Weighted(1.0, {"A": 1.0}))  # plain data: shared
    assert name_with(CalmRouting()) == name_with(CalmRouting())
    # a dispatcher wrapping another object is named for its env alone: replayed there, never in another env
    env = MineDispatchEnv(preset("simple", 7), EnvConfig(hours=0.3), suggest=Pinned("A"))
    assert trace_name(env, 0) == trace_name(env, 0) != name_with(Pinned("A"))


def test_a_wrapper_does_not_replay_the_traces_of_the_dispatcher_it_wraps(tmp_path):
    """A trace folder holding ``auction``'s shifts, evaluated with ``Pinned`` (which wraps ``auction``): the
    shift is ``Pinned``'s, as played anew."""
    cfg = LearnConfig(prior="suggest", suggest="auction", prior_beta=1.0, hidden=16, site_head_width=8, mixer_embed=8,
                      seed=3)
    mine = preset("simple", 7)

    def runner_with(make, learner=None):
        def make_env(slot: int, test_set: int | None) -> MineDispatchEnv:
            return MineDispatchEnv(mine, cfg.env_config(hours=0.3), suggest=make())
        learner = learner or Learner(cfg, make_env(0, None).spec, torch.device("cpu"))
        return Runner(cfg, learner.agent, make_env, torch.device("cpu")), learner

    runner, learner = runner_with(lambda: make_dispatcher("auction"))
    auction = runner.evaluate([0], [None], TraceStore(tmp_path))
    pinned, _ = runner_with(lambda: Pinned("A"), learner)
    got = pinned.evaluate([0], [None], TraceStore(tmp_path))
    fresh = pinned.run([0], [None], 0.0, np.random.default_rng(0), record=False)
    assert fresh[0].tons != auction[0].tons  # the wrapper does dispatch otherwise
    assert (got[0].tons, got[0].ret, pinned.replayed) == (fresh[0].tons, fresh[0].ret, 0)


def test_an_env_given_another_dispatcher_or_settings_names_other_traces():
    """The name is kept with the env for speed, but not past a change of its dispatcher or its settings."""
    env = MineDispatchEnv(preset("simple", 7), EnvConfig(hours=0.3), suggest=make_dispatcher("auction"))
    auction = trace_name(env, 0)
    env.suggest = make_dispatcher("sptf")
    assert trace_name(env, 0) == name_with(make_dispatcher("sptf")) != auction
    env.config = EnvConfig(hours=0.6)
    assert trace_name(env, 0) not in (auction, name_with(make_dispatcher("sptf")))
    weighted = Weighted(1.0, {"A": 1.0})
    env.suggest = weighted
    before = trace_name(env, 0)
    weighted.per_site["A"] = 2.0  # a setting changed in place
    assert trace_name(env, 0) != before


def test_a_trace_of_other_library_versions_is_not_used(monkeypatch):
    """numpy draws the shift's random numbers and scipy solves ``lp_dispatch``'s LP: a trace made with other
    versions (a study folder resumed after an upgrade) may hold answers these would not give."""
    auction = name_with(make_dispatcher("auction"))
    with monkeypatch.context() as patch:
        patch.setattr(np, "__version__", "0.0.1")
        source_digest.cache_clear()
        other = name_with(make_dispatcher("auction"))
    source_digest.cache_clear()
    assert other != auction == name_with(make_dispatcher("auction"))


def test_lp_dispatch_answers_a_mine_with_that_mines_plan_whatever_it_planned_before():
    """A replay skips the dispatcher's calls, so its answers must not depend on the shifts it was asked
    about before: ``lp_dispatch`` kept its flow plans by closures alone, and an env of several mines (a
    preset's test sets) answered one mine with the plan of another it had planned first."""
    from pitfleet.dispatch import LPDispatcher

    mines = [preset("moderate", 7).with_fleet_size(5), preset("moderate", 8).with_fleet_size(5)]
    views = [MineDispatchEnv(m, EnvConfig(hours=0.3)).view for m in mines]
    used = LPDispatcher()
    used.plan(views[0])
    fresh = LPDispatcher().plan(views[1])
    assert used.plan(views[1]).trips_per_h.tolist() == fresh.trips_per_h.tolist()
    assert LPDispatcher().plan(views[0]).trips_per_h.tolist() != fresh.trips_per_h.tolist()
