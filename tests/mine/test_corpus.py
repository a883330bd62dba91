"""The corpus of malformed mine files: each file under tests/corpus/mines/ is refused with one line.

Each file says what its error must hold in its first lines:

- ``# expect-field: FIELD``: the MineError's field (``mine.toml`` for the file itself);
- ``# expect: PHRASE``: a phrase the one-line message must contain (one line per phrase);
- ``# expect: valid``: the file is a valid mine (it tests something a reader could trip on, e.g. a BOM);
- ``# expect-cli: exit N``: ``pitfleet mine validate FILE`` also exits with N, printing one line, no traceback.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pitfleet.errors import MineError, PitfleetError
from pitfleet.mine import load_mine

CORPUS = Path(__file__).resolve().parents[1] / "corpus" / "mines"
FILES = sorted(CORPUS.glob("*.toml"))


def expectations(path: Path) -> tuple[str | None, list[str], int | None]:
    """(field or None for a valid file, phrases, CLI exit status or None) from the file's header comments."""
    field: str | None = None
    phrases: list[str] = []
    cli: int | None = None
    valid = False
    for line in path.read_text(encoding="utf-8").removeprefix("\ufeff").splitlines():
        if not line.startswith("# expect"):
            break
        key, _, value = line[2:].partition(": ")
        if key == "expect-field":
            field = value
        elif key == "expect" and value == "valid":
            valid = True
        elif key == "expect":
            phrases.append(value)
        elif key == "expect-cli":
            cli = int(value.removeprefix("exit "))
    assert valid or (field and phrases), f"{path.name}: no expectations in its header"
    return (None if valid else field), phrases, cli


def test_the_corpus_is_there():
    assert len(FILES) >= 100
    assert sum(expectations(path)[2] is not None for path in FILES) >= 5


@pytest.mark.parametrize("path", FILES, ids=[path.stem for path in FILES])
def test_corpus_file(path: Path):
    field, phrases, _ = expectations(path)
    if field is None:
        assert load_mine(path).name
        return
    with pytest.raises(MineError) as info:
        load_mine(path)
    err, message = info.value, str(info.value)
    expected_field = path.name if field == "mine.toml" else field
    assert err.field == expected_field, message
    assert message.startswith(f"{expected_field}: "), message
    for phrase in phrases:
        assert phrase in message, message
    assert "\n" not in message and "\r" not in message, message
    assert isinstance(err, PitfleetError)


CLI_FILES = [path for path in FILES if expectations(path)[2] is not None]


@pytest.mark.parametrize("path", CLI_FILES, ids=[path.stem for path in CLI_FILES])
def test_corpus_file_through_mine_validate(path: Path):
    field, phrases, status = expectations(path)
    result = subprocess.run([sys.executable, "-m", "pitfleet.cli", "mine", "validate", str(path)],
                            capture_output=True, text=True, env=os.environ.copy(), timeout=60)
    assert result.returncode == status, result.stderr
    assert "Traceback" not in result.stderr
    if field is None:
        assert "valid mine" in result.stdout
        return
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("pitfleet: error: "), lines[0]
    for phrase in phrases:
        assert phrase in lines[0], lines[0]
