"""One git revision lookup (``pitfleet._io.git_revision``), with its dirty flag; benchmarks use the same one."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pitfleet._io import git_revision


def test_outside_a_checkout_the_revision_is_unknown(tmp_path):
    assert git_revision(tmp_path) == "unknown"


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_revision_and_dirty_flag(tmp_path):
    def git(*argv: str) -> None:
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *argv], cwd=tmp_path, check=True,
                       capture_output=True)

    git("init", "-q")
    (tmp_path / "a.txt").write_text("1\n", encoding="utf-8")
    git("add", "a.txt")
    git("commit", "-qm", "one")
    clean = git_revision(tmp_path)
    assert re.fullmatch(r"[0-9a-f]{4,40}", clean), clean
    (tmp_path / "untracked.txt").write_text("x\n", encoding="utf-8")
    assert git_revision(tmp_path) == clean  # untracked files do not count
    (tmp_path / "a.txt").write_text("2\n", encoding="utf-8")
    assert git_revision(tmp_path) == f"{clean}+dirty"


def test_benchmarks_use_the_same_lookup():
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "benchmarks"))
    try:
        import _common
    finally:
        sys.path.remove(str(root / "benchmarks"))
    assert _common.git_revision is git_revision
