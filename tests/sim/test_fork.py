"""Forking a running shift: a fork that keeps its streams reproduces the original; a re-seeded one redraws
the future (breakdowns, closures) and is reproducible by its seed."""

from dataclasses import replace

import pytest

from pitfleet.dispatch import make_dispatcher
from pitfleet.mine import Events, preset
from pitfleet.sim import Engine, EventKind, SimConfig, SimView, shift_result
from pitfleet.sim.state import TruckState


def running(decisions=60, hours=2.0, seed=4, trucks=10):
    """A difficult shift with frequent breakdowns, shovel failures and closures after ``decisions`` sptf rounds."""
    events = Events(truck_mtbf_h=3.0, truck_mttr_h=0.5, shovel_mtbf_h=4.0, shovel_mttr_h=0.5,
                    closure_rate_per_h=3.0, closure_duration_min=20.0, service_time_cv=0.2)
    mine = replace(preset("difficult", 7).with_fleet_size(trucks), events=events)
    engine = Engine(mine, SimConfig(hours=hours, seed=seed))
    view = SimView(engine)
    sptf = make_dispatcher("sptf")
    for _ in range(decisions):
        engine.apply(sptf.decide(view, engine.run_until_decision()))
    engine.run_until_decision()
    return engine, view, sptf


def finish(engine, view, dispatcher):
    while True:
        trucks = engine.run_until_decision()
        if engine.done:
            return shift_result(engine, "sptf")
        engine.apply(dispatcher.decide(view, trucks))


def future_events(engine):
    """(time, kind, index) of the breakdowns and closures an engine has drawn but not yet seen."""
    kinds = (EventKind.TRUCK_FAIL, EventKind.SHOVEL_FAIL, EventKind.CLOSURE_START)
    live = [(t, k, a) for t, _s, k, a, b in engine._heap if k in kinds
            and (k != EventKind.TRUCK_FAIL or b == engine.trucks[a].fail_epoch)]
    return sorted(live)


def test_a_fork_with_its_streams_continued_like_the_original_gives_the_identical_shift():
    engine, view, sptf = running()
    fork = view.fork()
    assert fork.view.time_s == view.time_s and fork.pending() == engine.pending()
    original = finish(engine, view, sptf)
    fork.run(sptf)
    copied = fork.result("sptf")
    assert copied == original
    assert original.tons_delivered > 0 and original.truck_breakdowns > 0


def test_a_fork_leaves_the_original_untouched():
    engine, view, sptf = running()
    before = (engine.now, engine.pending(), [t.state for t in engine.trucks], list(engine._heap))
    fork = view.fork(seed=1)
    fork.run(sptf)
    assert fork.done and not engine.done
    assert (engine.now, engine.pending(), [t.state for t in engine.trucks], list(engine._heap)) == before


def test_a_reseeded_fork_redraws_future_breakdowns_and_closures_and_its_seed_reproduces_it():
    engine, _view, sptf = running()
    now = engine.now
    a, b, c = engine.fork(seed=11), engine.fork(seed=11), engine.fork(seed=12)
    assert future_events(a) == future_events(b)
    assert future_events(a) != future_events(engine) and future_events(a) != future_events(c)
    assert all(t >= now for t, _k, _a in future_events(a))
    # closures that had started keep their place in the schedule; those to come are new
    started = [cl for cl in engine.closure_schedule if cl[0] <= now]
    assert [cl for cl in a.closure_schedule if cl[0] <= now] == started
    assert [cl for cl in a.closure_schedule if cl[0] > now] != [cl for cl in engine.closure_schedule if cl[0] > now]
    fa, fb = SimView(a).fork(), SimView(b).fork()  # forks of forks: same seed, same decisions, same shift
    fa.run(sptf)
    fb.run(sptf)
    assert fa.result("sptf") == fb.result("sptf")


def test_repairs_in_progress_keep_their_known_end_in_a_reseeded_fork():
    engine, _view, _sptf = running(decisions=150)
    repairs = sorted((t, a) for t, _s, k, a, b in engine._heap
                     if k == EventKind.TRUCK_REPAIR and b == engine.trucks[a].epoch)
    broken = [t.index for t in engine.trucks if t.state == TruckState.BROKEN]
    assert broken, "the scenario needs a truck under repair"
    fork = engine.fork(seed=3)
    assert sorted((t, a) for t, _s, k, a, b in fork._heap
                  if k == EventKind.TRUCK_REPAIR and b == fork.trucks[a].epoch) == repairs
    assert not any(k == EventKind.TRUCK_FAIL and a in broken and b == fork.trucks[a].fail_epoch
                   for _t, _s, k, a, b in fork._heap)  # a broken truck's next failure is drawn at its repair


def test_a_fork_with_a_horizon_stops_there():
    engine, view, sptf = running()
    fork = view.fork(seed=2, horizon_s=600.0)
    fork.run(sptf)
    assert fork.done and fork.view.time_s == pytest.approx(engine.now + 600.0)
    assert fork.tons_delivered() >= sum(engine.sites[d.symbol].tons for d in engine.mine.dumps)


def test_a_fork_shares_only_what_no_shift_changes():
    engine, _view, _sptf = running()
    fork = engine.fork(seed=5)
    assert fork.mine is engine.mine and fork.router is engine.router and fork._times_cache is engine._times_cache
    assert all(x is not y for x, y in zip(fork.trucks, engine.trucks, strict=True))
    assert all(x.rng is not y.rng for x, y in zip(fork.trucks, engine.trucks, strict=True))
    assert fork._heap is not engine._heap and fork.lanes[0] is not engine.lanes[0]
