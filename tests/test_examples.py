"""Every shipped example under ``examples/`` is shown, validated, rendered and simulated by the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from pitfleet.mine import load_mine

from .cli.test_cli import PNG_SIGNATURE, run_main

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.toml"))


def test_there_are_examples():
    assert EXAMPLES, "no examples/*.toml found"


@pytest.fixture(params=EXAMPLES, ids=[p.name for p in EXAMPLES])
def example(request, tmp_path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "200")
    return request.param


def test_example_shows(example, capsys):
    code, out, err = run_main(["mine", "show", str(example)], capsys)
    assert (code, err) == (0, "")
    mine = load_mine(example)
    assert mine.name in out and "Sites" in out and "events:" in out
    for site in mine.sites:
        assert site.name in out


def test_example_validates(example, capsys):
    code, out, err = run_main(["mine", "validate", str(example)], capsys)
    assert (code, err) == (0, "")
    assert "valid mine" in out


def test_example_renders(example, capsys, tmp_path):
    code, _, err = run_main(["mine", "render", str(example), "-o", "map.png"], capsys)
    assert (code, err) == (0, "")
    assert (tmp_path / "map.png").read_bytes()[:8] == PNG_SIGNATURE
    image = imread(tmp_path / "map.png")
    mine = load_mine(example)
    rows, cols = mine.grid.shape
    assert image.shape[0] >= rows and image.shape[1] >= cols  # at least a pixel per cell
    assert len(np.unique(image.reshape(-1, image.shape[-1]), axis=0)) >= 4  # terrain, roads, sites: not blank


def test_example_simulates(example, capsys, tmp_path):
    code, _, err = run_main(["simulate", "--mine", str(example), "--hours", "1", "--json", "k.json"], capsys)
    assert (code, err) == (0, "")
    data = json.loads((tmp_path / "k.json").read_text(encoding="utf-8"))
    assert data["hours"] == 1 and data["tons_delivered"] > 0
