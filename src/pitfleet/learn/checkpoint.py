"""Checkpoint files: written atomically, read without running code, checked on load, one-line errors.

A checkpoint holds tensors and plain values only (dicts, lists, tuples, str, int, float, bool, None): numpy
arrays are stored as tensors and numpy scalars as Python numbers, so it loads with ``torch.load(...,
weights_only=True)``, which refuses any other Python object instead of building it (a pickle can carry code).
Checkpoints written before this (``pitfleet-checkpoint-1``) held numpy arrays; they are refused with the
command that converts one the user trusts (``pitfleet checkpoint upgrade``, the only place that loads a file
with ``weights_only=False``).

The env a checkpoint was trained on is its ``spec`` (``EnvSpec.to_dict()``); checkpoints written before held the
same values as a ``spaces`` dict, which ``checkpoint_spec`` reads too.
"""

from __future__ import annotations

import pickle
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pitfleet import _io
from pitfleet.env.spec import EnvSpec
from pitfleet.errors import PitfleetError

FORMAT = "pitfleet-checkpoint-2"
"""format tag of the checkpoints written now: tensors and plain values only"""
OLD_FORMATS = ("pitfleet-checkpoint-1",)
"""earlier tags: accepted when such a file happens to hold plain values only, else ``checkpoint upgrade``"""


class CheckpointError(PitfleetError):
    """A checkpoint that cannot be read or does not fit."""


def to_plain(value: Any) -> Any:
    """``value`` with numpy arrays as tensors and numpy scalars as Python numbers, recursively.

    Dicts, lists and tuples keep their type; tensors and plain values pass through. Anything else is a
    ``TypeError``: it would not load under ``weights_only=True``.
    """
    if isinstance(value, np.generic):  # before float: np.float64 is a float subclass that pickles as numpy
        return value.item()
    if isinstance(value, torch.Tensor) or value is None or isinstance(value, bool | int | float | str | bytes):
        return value
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value).copy())
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [to_plain(v) for v in value]
    if isinstance(value, tuple):
        return tuple(to_plain(v) for v in value)
    if isinstance(value, torch.dtype | torch.device | torch.Size):
        return value
    raise TypeError(f"checkpoint: cannot store a {type(value).__name__}; use tensors and plain values")


def checkpoint_spec(data: Mapping[str, Any], source: str = "checkpoint") -> EnvSpec:
    """The env spec a loaded checkpoint was trained on: its ``spec``, or the ``spaces`` dict of earlier ones.

    Raises:
        CheckpointError: it records neither, or one with missing or malformed values.
    """
    raw = data.get("spec", data.get("spaces"))
    try:
        if raw is None:
            raise KeyError("spec")
        return EnvSpec.from_dict(raw)
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"checkpoint: {source} is incomplete ({type(err).__name__}: {err}); "
                              "use another checkpoint") from None


def save_checkpoint(data: dict[str, Any], path: str | Path) -> Path:
    """Write ``data`` (plus the format tag) to ``path`` atomically: a crash leaves the old file whole.

    The values go through :func:`to_plain`; the file gets the permissions of any file the user creates.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    plain = to_plain({**data, "format": FORMAT})
    _io.atomic_write_bytes(path, lambda f: torch.save(plain, f))  # streamed: no copy of a replay in memory
    return path


def _unsafe_globals(path: Path) -> list[str]:
    """The Python objects a checkpoint's pickle names beyond the weights-only allow-list (read, not run)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return list(torch.serialization.get_unsafe_globals_in_checkpoint(str(path)))
    except Exception:  # not a zip checkpoint, or a damaged pickle: nothing to name
        return []


def upgrade_hint(path: str | Path) -> str:
    """How to convert a trusted old checkpoint."""
    return f"if you trust the file, convert it with: pitfleet checkpoint upgrade {path}"


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint without running code from it, or raise CheckpointError naming the file and the fix."""
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"checkpoint: {path} is a folder, not a checkpoint file; give a .pt file from "
                              "runs/<name>/checkpoints/")
    if not path.is_file():
        raise CheckpointError(f"checkpoint: {path} does not exist; give a .pt file from runs/<name>/checkpoints/")
    try:
        with warnings.catch_warnings():  # torch warns about foreign pickles: the one-line error below says it all
            warnings.simplefilter("ignore")
            data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        names = _unsafe_globals(path)
        if names and all(name.split(".")[0] == "numpy" for name in names):
            raise CheckpointError(f"checkpoint: {path} was written by an older pitfleet (it holds numpy objects, "
                                  f"and checkpoints are no longer loaded with arbitrary Python objects); "
                                  f"{upgrade_hint(path)}") from None
        if names:
            raise CheckpointError(f"checkpoint: {path} holds Python objects ({', '.join(names[:3])}) that pitfleet "
                                  "does not load, so nothing in it was run; it is not a pitfleet checkpoint: use "
                                  "one written by pitfleet train") from None
        raise CheckpointError(f"checkpoint: {path} is corrupt or not a pitfleet checkpoint (it holds more than "
                              "tensors and plain values); use another checkpoint or retrain") from None
    except Exception as err:
        raise CheckpointError(f"checkpoint: {path} is corrupt or not a pitfleet checkpoint ({type(err).__name__}); "
                              "use another checkpoint or retrain") from None
    if not isinstance(data, dict) or data.get("format") not in (FORMAT, *OLD_FORMATS):
        raise CheckpointError(f"checkpoint: {path} is not a {FORMAT} file; use a checkpoint written by "
                              "pitfleet train")
    return data


def upgrade_checkpoint(source: str | Path, target: str | Path) -> Path:
    """Convert a checkpoint of an earlier format to the current one (written atomically to ``target``).

    This loads ``source`` with ``weights_only=False``: the file's pickle may run code. Call it only for a file
    the user trusts and asked to convert (``pitfleet checkpoint upgrade``).

    Raises:
        CheckpointError: ``source`` is missing, unreadable or not a pitfleet checkpoint.
    """
    source, target = Path(source), Path(target)
    if not source.is_file():
        raise CheckpointError(f"checkpoint upgrade: {source} does not exist; give a .pt file")
    try:
        data = torch.load(source, map_location="cpu", weights_only=False)
    except Exception as err:
        raise CheckpointError(f"checkpoint upgrade: {source} is corrupt or not a checkpoint "
                              f"({type(err).__name__}); use another file") from None
    if not isinstance(data, dict) or data.get("format") not in (FORMAT, *OLD_FORMATS):
        raise CheckpointError(f"checkpoint upgrade: {source} is not a pitfleet checkpoint; give a checkpoint "
                              "written by pitfleet train")
    try:
        save_checkpoint({k: v for k, v in data.items() if k != "format"}, target)
    except TypeError as err:
        raise CheckpointError(f"checkpoint upgrade: {source} holds values a checkpoint cannot keep ({err}); "
                              "retrain instead") from None
    load_checkpoint(target)  # the result loads safely
    return target


def untrained_checkpoint(cfg: Any, env: Any, *, hours: float = 1.0, weights_seed: int = 0) -> dict[str, Any]:
    """The checkpoint a run of ``cfg`` would write before any update, for ``env`` (a ``MineDispatchEnv``):
    its greedy policy is the prior's (what tests and benchmarks compare a trained policy with).

    Args:
        cfg: the learner's settings (a ``LearnConfig``).
        env: the env it acts in; its settings (decision window, prior features) and its suggesting dispatcher's
            name go into the checkpoint's ``env_config``.
        hours: the shift length the checkpoint records.
        weights_seed: seeds the initial weights (in a generator of its own; torch's global one is untouched).

    Returns:
        A checkpoint dict, for :func:`save_checkpoint` or ``LearnedPolicy``.
    """
    from pitfleet.learn.learner import Learner

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(weights_seed)
        learner = Learner(cfg, env.spec, torch.device("cpu"))
    settings = env.config
    suggest = getattr(env.suggest, "name", "") if env.suggest is not None else ""
    env_config = {"decision_window_s": settings.decision_window_s, "hours": hours,
                  "sensing_radius_cells": cfg.sensing_radius_cells, "wait_action": cfg.wait_action,
                  "suggest": suggest, "prior_features": settings.prior_features,
                  "prior_scale_s": settings.prior_scale_s}
    return {"config": cfg.to_dict(), "learner": learner.state_dict(), "env_config": env_config,
            "spec": env.spec.to_dict()}
