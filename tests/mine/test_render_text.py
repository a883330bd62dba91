"""Names drawn into figures are sanitised: no control byte reaches matplotlib (and its warnings on stderr)."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import pytest

from pitfleet.learn.plot import plot_runs
from pitfleet.mine import preset, render_png
from pitfleet.mine.render import figure_text
from pitfleet.sim.engine import Engine, SimConfig
from pitfleet.sim.render import render_shift_png

HOSTILE = ["\x1b[31mRED\x1b[0m", "car\rriage", "nul\x00byte", "a $\\frac{$ b", "bidi\u202eevil\x85"]


@pytest.mark.parametrize("name", HOSTILE)
def test_figure_text_has_no_control_characters(name: str) -> None:
    text = figure_text(name)
    assert all(ch.isprintable() for ch in text), text
    assert text.count("$") == text.count(r"\$")


@pytest.mark.parametrize("name", HOSTILE[:4])
def test_a_mine_named_with_control_characters_renders_without_warnings(tmp_path: Path, name: str) -> None:
    mine = replace(preset("simple", 1), name=name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        render_png(mine, tmp_path / "a.png")


def test_a_shift_render_of_such_a_mine_has_no_warnings(tmp_path: Path) -> None:
    mine = replace(preset("simple", 1), name=HOSTILE[0] + HOSTILE[2])
    engine = Engine(mine, SimConfig(hours=0.05, seed=1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        render_shift_png(engine, tmp_path / "s.png")


def test_a_plot_of_a_run_named_with_control_characters_has_no_warnings(tmp_path: Path) -> None:
    run = tmp_path / "run\x1b[31m"
    run.mkdir()
    (run / "metrics.csv").write_text("step,return,loss,eval_tons\n1,2,3,4\n2,3,2,5\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot_runs([run], tmp_path / "p.png")
