"""Shift traces (``pitfleet.learn.traces``): what a trace file may hold, and what a trace is named by."""

import json

import numpy as np
import pytest

from pitfleet.learn.traces import TRACE_FORMAT, ShiftTrace, TraceStore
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
