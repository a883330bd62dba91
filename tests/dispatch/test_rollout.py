"""The rollout dispatcher: a sensible choice on a two-shovel mine, reproducible shifts, bounded settings, CLI."""

import numpy as np
import pytest

from pitfleet.cli import main
from pitfleet.dispatch import Rollout, make_dispatcher
from pitfleet.errors import ConfigError
from pitfleet.sim import Decision, SimConfig, simulate

from .test_dispatchers import queue_at_a, two_shovel_mine


def test_a_free_truck_is_sent_past_the_long_queue_to_the_idle_shovel():
    engine, view = queue_at_a()
    rollout = Rollout(horizon_min=20, forks=2)
    rollout.reset(np.random.default_rng(0))
    assert rollout.options(view, 0) == ["B", "A"]
    decision = rollout.decide(view, [0])[0]
    assert decision == Decision("B", 0) and rollout.fallbacks == 0
    # the lookahead agrees: B scores higher than A on the same re-seeded futures
    decided = {0: Decision("B")}
    assert rollout.value(view, 0, "B", decided, 7) > rollout.value(view, 0, "A", decided, 7)
    assert engine.pending() == [0]  # deciding forked the shift and left it where it was


def test_the_same_seed_gives_the_same_shift_and_no_fork_fails():
    mine = two_shovel_mine(4)
    config = SimConfig(hours=0.5, seed=2)
    a, b = Rollout(horizon_min=10), Rollout(horizon_min=10)
    first, second = simulate(mine, a, config), simulate(mine, b, config)
    assert first.to_json() == second.to_json()
    assert first.tons_delivered > 0 and a.fallbacks == 0 and b.fallbacks == 0


def test_top_k_bounds_the_candidates_to_sptfs_best():
    _engine, view = queue_at_a()
    assert Rollout(top_k=1).options(view, 0) == ["B"]
    rollout = Rollout(top_k=1)
    rollout.reset(np.random.default_rng(0))
    assert rollout.decide(view, [0]) == make_dispatcher("sptf").decide(view, [0])


def test_a_failing_lookahead_falls_back_to_sptf():
    _engine, view = queue_at_a()
    rollout = Rollout(horizon_min=10)
    rollout.reset(np.random.default_rng(0))

    def broken(*args, **kwargs):
        raise ValueError("no fork today")

    rollout.value = broken  # type: ignore[method-assign]
    assert rollout.decide(view, [0]) == make_dispatcher("sptf").decide(view, [0])
    assert rollout.fallbacks == 1 and "no fork today" in (rollout.last_error or "")


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"horizon_min": 0}, "horizon_min"), ({"horizon_min": 1e9}, "horizon_min"), ({"forks": 0}, "forks"),
    ({"forks": 1000}, "forks"), ({"top_k": 0}, "top_k"), ({"queue_penalty": -1.0}, "queue_penalty"),
    ({"base": "lp_dispatch"}, "base"),
])
def test_settings_out_of_range_are_refused(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        Rollout(**kwargs)


def test_simulate_with_the_rollout_policy(capsys):
    code = main(["simulate", "--mine", "simple", "--policy", "rollout", "--hours", "0.2"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "policy rollout" in out


def test_rollout_auction_looks_ahead_over_auction():
    rollout = make_dispatcher("rollout_auction")
    assert isinstance(rollout, Rollout) and rollout.name == "rollout_auction" and rollout.base == "auction"
    _engine, view = queue_at_a()
    # auction's own choice is the candidate to beat, whatever sptf ranks first
    auction = make_dispatcher("auction").decide(view, [0])[0]
    assert rollout.options(view, 0, auction.site)[0] == auction.site


def test_rollout_auction_with_one_candidate_is_auction_over_a_whole_shift():
    mine = two_shovel_mine(5)
    config = SimConfig(hours=1.0, seed=3)
    alone = simulate(mine, Rollout(base="auction", top_k=1), config)
    auction = simulate(mine, make_dispatcher("auction"), config)
    assert alone.tons_delivered > 0
    assert alone.to_json() == auction.to_json().replace('"policy": "auction"', '"policy": "rollout_auction"')
    # with its two candidates it is a different dispatcher on the same shift (same seed, reproducible)
    looked = simulate(mine, Rollout(base="auction"), config)
    assert looked.to_json() == simulate(mine, Rollout(base="auction"), config).to_json()


def test_rollout_auction_keeps_auctions_choice_unless_a_candidate_beats_it_by_the_margin():
    # with both candidates forked and a margin no fork can beat, every decision is auction's own: the margin
    # goes to auction's choice, not to sptf's best (on this shift the two rules differ)
    mine = two_shovel_mine(5)
    config = SimConfig(hours=1.0, seed=3)
    auction = simulate(mine, make_dispatcher("auction"), config)
    assert auction.to_json() != simulate(mine, make_dispatcher("sptf"), config).to_json().replace(
        '"policy": "sptf"', '"policy": "auction"')
    held = simulate(mine, Rollout(base="auction", margin=1e9), config)
    assert held.to_json() == auction.to_json().replace('"policy": "auction"', '"policy": "rollout_auction"')
