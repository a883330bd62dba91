"""Checkpoint files: written atomically, checked on load (format, spaces, mine), one-line errors."""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from pitfleet.errors import PitfleetError

FORMAT = "pitfleet-checkpoint-1"


class CheckpointError(PitfleetError):
    """A checkpoint that cannot be read or does not fit."""


def save_checkpoint(data: dict[str, Any], path: str | Path) -> Path:
    """Write ``data`` (plus the format tag) to ``path`` atomically: a crash leaves the old file whole."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, **data}, buffer)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(buffer.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint, or raise CheckpointError naming the file and what to do."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint: {path} does not exist; give a .pt file from runs/<name>/checkpoints/")
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:
        raise CheckpointError(f"checkpoint: {path} is corrupt or not a pitfleet checkpoint ({type(err).__name__}); "
                              "use another checkpoint or retrain") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint: {path} is not a {FORMAT} file; use a checkpoint written by "
                              "pitfleet train")
    return data
