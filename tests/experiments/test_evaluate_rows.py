"""evaluate() with a row file: rows land as shifts finish, a resumed run equals an uninterrupted one, Ctrl-C keeps
what was written, and worker processes hold none of the parent's locks."""

from __future__ import annotations

import multiprocessing
import os
import time

import pytest

from pitfleet._io import ExclusiveLock
from pitfleet.errors import PitfleetError
from pitfleet.experiments import (
    EVAL_KEY,
    EvalTask,
    EvaluationInterrupted,
    RowFile,
    evaluate,
    evaluation_grid,
    make_tasks,
    summarise,
)
from pitfleet.experiments.workers import close_inherited

POLICIES, MINES, SETS, SEEDS, HOURS = ["greedy", "random"], ["simple"], [1, 2], [0, 1, 2], 0.2


def tasks() -> list[EvalTask]:
    return make_tasks(POLICIES, MINES, SETS, SEEDS, HOURS, None)


def row_file(path, **kwargs) -> RowFile:
    grid = evaluation_grid(POLICIES, MINES, SETS, SEEDS, HOURS, None)
    return RowFile(path, EVAL_KEY, grid, what="--json", extra={"revision": "test"}, **kwargs)


@pytest.mark.parametrize("workers", [1, 2])
def test_rows_are_in_the_file_while_the_run_goes_on(tmp_path, workers):
    path = tmp_path / "rows.jsonl"
    seen: list[tuple[int, int]] = []

    def progress(done: int, total: int) -> None:
        seen.append((done, len(path.read_text().splitlines())))

    with row_file(path) as out:
        rows = evaluate(tasks(), workers, progress=progress, out=out)
    assert seen == [(i, i) for i in range(1, len(rows) + 1)]


def test_a_resumed_run_after_a_kill_mid_line_equals_an_uninterrupted_one(tmp_path):
    whole = tmp_path / "whole.jsonl"
    with row_file(whole) as out:
        rows = evaluate(tasks(), 1, out=out)
    assert rows == [dict(r) for r in rows] and len(rows) == 12
    lines = whole.read_bytes().splitlines(keepends=True)
    cut = tmp_path / "cut.jsonl"
    cut.write_bytes(b"".join(lines[:5]) + lines[5][:100])
    ran: list[int] = []
    with row_file(cut, resume=True, note=lambda _: None) as out:
        assert out.resumed == 5
        resumed = evaluate(tasks(), 2, progress=lambda done, _: ran.append(done), out=out)
    assert ran[0] == 5 and ran[-1] == 12 and len(ran) == 1 + 7  # only the 7 missing shifts ran
    assert set(cut.read_bytes().splitlines()) == set(whole.read_bytes().splitlines())
    assert cut.read_bytes() == whole.read_bytes()  # in task order, too
    assert resumed == rows
    assert summarise(resumed) == summarise(rows)


def test_a_file_with_rows_outside_the_grid_is_refused(tmp_path):
    path = tmp_path / "rows.jsonl"
    with row_file(path) as out:
        evaluate(tasks(), 1, out=out)
    with row_file(path, resume=True) as out, pytest.raises(PitfleetError, match="outside this grid"):
        evaluate([t for t in tasks() if t.seed != 2], 1, out=out)


@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_stops_the_workers_and_keeps_the_rows_written(tmp_path, workers):
    path = tmp_path / "rows.jsonl"

    def progress(done: int, total: int) -> None:
        if done == 3:
            raise KeyboardInterrupt

    with row_file(path) as out, pytest.raises(EvaluationInterrupted) as stop:
        evaluate(tasks(), workers, progress=progress, out=out)
    assert (stop.value.kept, stop.value.total) == (3, 12)
    assert "3 of 12 rows kept" in str(stop.value) and "--resume" in str(stop.value)
    assert len(path.read_text().splitlines()) == 3
    deadline = time.monotonic() + 3
    while multiprocessing.active_children() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not multiprocessing.active_children()
    with row_file(path, resume=True) as out:
        assert out.resumed == 3


def test_a_forked_child_does_not_hold_the_parents_lock(tmp_path):
    lock_path = tmp_path / ".rows.jsonl.lock"
    lock = ExclusiveLock(lock_path, "rows").acquire()
    st = os.stat(lock_path)
    ctx = multiprocessing.get_context("fork")
    ready, go = ctx.Event(), ctx.Event()

    def child() -> None:
        close_inherited([(st.st_dev, st.st_ino)])
        ready.set()
        go.wait(5)

    process = ctx.Process(target=child)
    process.start()
    try:
        assert ready.wait(5)
        lock.release()
        with ExclusiveLock(lock_path, "rows"):  # free although the child, forked while it was held, still lives
            assert process.is_alive()
    finally:
        go.set()
        process.join(5)
