"""The time-weighted ETA of pitfleet reproduce (CostEta), on a fake clock; and its place in the progress line."""

from __future__ import annotations

import io

import pytest
from rich.progress import Progress

from pitfleet.experiments.eta import CostEta
from pitfleet.progress import EtaColumn, PlainProgress


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_a_long_cell_outweighs_many_short_ones():
    clock = Clock()
    # 100 shifts of 2 s and one 15-minute training run: by count 99 % would be done after the shifts
    costs = [(f"shift{i}", 2.0) for i in range(100)] + [("train", 900.0)]
    eta = CostEta(costs, workers=1, clock=clock)
    assert eta.remaining_s() == pytest.approx(1100.0)  # before any cell finished: the estimates as they are
    for i in range(100):
        eta.start(f"shift{i}")
        clock.now += 2.0
        eta.finish(f"shift{i}")
    assert eta.rate() == pytest.approx(1.0)
    assert eta.remaining_s() == pytest.approx(900.0)  # the training run is what is left, not 1 % of the time


def test_a_slow_machine_scales_the_rest_by_the_measured_rate():
    clock = Clock()
    eta = CostEta([("a", 10.0), ("b", 10.0), ("c", 30.0)], workers=1, clock=clock)
    eta.start("a")
    clock.now += 30.0  # three times the estimate
    eta.finish("a")
    assert eta.rate() == pytest.approx(3.0)
    assert eta.remaining_s() == pytest.approx(3.0 * 40.0)
    eta.start("b")
    clock.now += 10.0  # b runs at the same rate: 30 s in all, 20 s left of it
    assert eta.remaining_s() == pytest.approx(20.0 + 90.0)
    clock.now += 50.0  # past its scaled estimate: it counts as 0 left, never negative
    assert eta.remaining_s() == pytest.approx(90.0)
    eta.finish("b")
    assert eta.rate() == pytest.approx((30.0 + 60.0) / 20.0)
    assert eta.remaining_s() == pytest.approx(4.5 * 30.0)


def test_the_work_is_spread_over_the_workers_but_one_cell_runs_on_one():
    clock = Clock()
    eta = CostEta([(i, 10.0) for i in range(8)], workers=4, clock=clock)
    assert eta.remaining_s() == pytest.approx(20.0)
    eta = CostEta([("long", 100.0), ("short", 10.0)], workers=4, clock=clock)
    assert eta.remaining_s() == pytest.approx(100.0)  # not 110 / 4: the long cell alone takes 100 s


def test_failed_cells_leave_the_rate_alone_and_nothing_left_is_zero():
    clock = Clock()
    eta = CostEta([("a", 10.0), ("b", 10.0)], workers=2, clock=clock)
    eta.start("a")
    eta.start("b")
    clock.now += 1.0
    eta.finish("a", ok=False)  # a cell that failed at once says nothing of the machine's speed
    assert eta.rate() == 1.0
    assert eta.remaining_s() == pytest.approx(9.0)
    clock.now += 4.0
    eta.finish("b")
    assert eta.rate() == pytest.approx(0.5)
    assert eta.left() == 0
    assert eta.remaining_s() == 0.0
    eta.finish("b")  # twice, or an unknown key: ignored
    eta.start("nothing")
    assert eta.remaining_s() == 0.0


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="workers"):
        CostEta([], workers=0)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="estimated cost"):
            CostEta([("a", bad)])
    with pytest.raises(ValueError, match="twice"):
        CostEta([("a", 1.0), ("a", 2.0)])


def test_plain_progress_shows_a_tasks_own_eta():
    clock = Clock()
    eta = CostEta([("a", 10.0), ("b", 600.0)], workers=1, clock=clock)
    bar = PlainProgress("cells", io.StringIO(), interval_s=60)
    task = bar.add_task("reproduce", total=2, completed=0, eta=eta.remaining_s)
    started = bar._tasks[task].started
    eta.start("a")
    clock.now += 20.0
    eta.finish("a")
    bar.update(task, completed=1)
    # by count the other cell would take as long as the first (20 s); by cost it takes 600 s at rate 2
    assert bar.line(task, now=started + 20.0) == "reproduce: 1/2 cells, 20s elapsed, ETA 20m00s"
    bar.update(task, completed=2)
    assert bar.line(task, now=started + 40.0).endswith(", ETA 0s")


def test_the_rich_column_shows_a_tasks_own_eta():
    progress = Progress(disable=True)
    task_id = progress.add_task("reproduce", total=5, completed=1, eta=lambda: 3725.0)
    assert EtaColumn().render(progress.tasks[task_id]).plain == "1:02:05"
    progress.update(task_id, eta=lambda: None)
    assert EtaColumn().render(progress.tasks[task_id]).plain == "-:--:--"


def test_reproduce_shows_the_cost_weighted_eta(tmp_path, monkeypatch):
    import pitfleet.experiments.backends as backends
    import pitfleet.progress as progress
    from pitfleet.experiments.reproduce import plan, reproduce

    p = plan("tiny", ["scaling", "fleet"])
    seen: list[tuple[str, float]] = []
    given: dict[str, object] = {}

    class Recording(PlainProgress):
        def add_task(self, description, start=True, total=100.0, completed=0, visible=True, **fields):
            given["eta"] = fields.get("eta")
            return super().add_task(description, start, total, completed, visible, **fields)

    class Fake:
        def run(self, cells, out, started, finished):
            for cell in cells:
                started(cell)
                seen.append((cell["suite"], given["eta"]()))
                finished(cell, {"status": "failed", "error": "not run", "wall_s": 0.0})

    monkeypatch.setattr(progress, "progress_bar", lambda label: Recording(label, io.StringIO(), 60))
    monkeypatch.setattr(backends, "make_backend", lambda *args: Fake())
    reproduce(p, tmp_path / "out", workers=1, report=False, log=lambda _line: None)
    costs = [c.est_s for suite in p.suites for c in p.cells[suite]]
    assert [s for s, _ in seen] == [c.suite for suite in p.suites for c in p.cells[suite]]
    for i, (_, eta) in enumerate(seen):  # each cell's ETA as it starts: the estimates of it and the cells after it
        assert eta == pytest.approx(sum(costs[i:]), rel=0.01, abs=0.05)
    first_fleet = next(i for i, (s, _) in enumerate(seen) if s == "fleet")
    # when the scaling cells are done most of the time is gone, though most of the cells are left
    assert seen[first_fleet][1] < 0.2 * seen[0][1] and first_fleet < len(seen) / 2
