"""Turn what a user typed (a preset name or a mine file path) into a Mine."""

from __future__ import annotations

from pathlib import Path

from pitfleet.errors import MineError
from pitfleet.mine.files import import_command, load_mine
from pitfleet.mine.model import Mine
from pitfleet.mine.presets import DIFFICULTIES, preset


def resolve_mine(spec: str, test_set: int | None = None) -> Mine:
    """A preset by name (with its test set, default 1) or a mine file by path.

    Raises:
        MineError: the name is neither a preset nor an existing file, the file is invalid, or a test set was
            given for a mine file.
    """
    if spec in DIFFICULTIES:
        return preset(spec, 1 if test_set is None else test_set)
    path = Path(spec)
    if path.exists():  # a folder, device or FIFO reaches load_mine, which refuses it by name
        if test_set is not None:
            raise MineError("test_set", f"applies to presets only, but {spec} is a mine file", "drop `test_set`")
        return load_mine(path)
    raise MineError("mine", f"{spec!r} is neither a preset nor a mine file", unknown_mine_fix(spec))


def unknown_mine_fix(spec: str) -> str:
    """The fix for a mine that is neither a preset nor a file: an OpenMines ``.json`` name gets the import."""
    fix = f"use {', '.join(DIFFICULTIES)} or a .toml path"
    if spec.lower().endswith(".json"):
        fix += f" (an OpenMines config is converted first: {import_command(spec)})"
    return fix
