"""The corpus of bad command lines (tests/corpus/cli_cases.toml): each is refused with exit status 2 and one line.

Every case runs in-process through ``pitfleet.cli.main`` in a scratch folder; see the corpus file for what the
folder holds. Add a case by adding a ``[[case]]`` table there.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest

from pitfleet.mine import dumps_mine, preset

from .test_cli import assert_one_line_error, broken_mine_text, run_main
from .test_simulate_cli import _without_depot

CORPUS = Path(__file__).resolve().parents[1] / "corpus" / "cli_cases.toml"
CASES = tomllib.loads(CORPUS.read_text(encoding="utf-8"))["case"]


def test_corpus_is_well_formed():
    ids = [case["id"] for case in CASES]
    assert len(ids) == len(set(ids)), "case ids repeat"
    for case in CASES:
        assert set(case) <= {"id", "argv", "phrases", "env"}, case
        assert isinstance(case["argv"], list) and case["phrases"], case


@pytest.fixture
def scratch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "160")
    monkeypatch.delenv("PITFLEET_PROGRESS_INTERVAL_S", raising=False)
    text = dumps_mine(preset("simple", 1))
    (tmp_path / "good.toml").write_text(text, encoding="utf-8")
    (tmp_path / "broken.toml").write_text(broken_mine_text(), encoding="utf-8")
    (tmp_path / "nodepot.toml").write_text(_without_depot(text), encoding="utf-8")
    (tmp_path / "afile.txt").write_text("not a folder\n", encoding="utf-8")
    (tmp_path / "folder").mkdir()
    (tmp_path / "locked").mkdir()
    real_access = os.access

    def access(path, mode, *args, **kwargs):  # "locked" is not writable, even when the tests run as root
        if Path(path).name == "locked" and mode & os.W_OK:
            return False
        return real_access(path, mode, *args, **kwargs)

    monkeypatch.setattr(os, "access", access)
    return tmp_path


@pytest.mark.parametrize("case", CASES, ids=[case["id"] for case in CASES])
def test_bad_command_line_is_one_line_exit_2(scratch, capsys, monkeypatch, case):
    for name, value in case.get("env", {}).items():
        monkeypatch.setenv(name, value)
    code, out, err = run_main(case["argv"], capsys)
    assert code == 2, (code, out, err)
    assert out == "", out
    assert_one_line_error(err, *case["phrases"])
    assert not (scratch / "no").exists()  # a missing output folder is never created
