"""A training run's folder: one writer at a time, --force and --resume checks, metrics.csv kept whole.

:func:`open_run` takes an exclusive lock on ``<run>/.lock`` (see :class:`pitfleet._io.ExclusiveLock`) before it
looks at or deletes anything, and the caller keeps it for the whole run: a second ``pitfleet train`` (or
``--force``, or a second ``--resume``) on the same folder is refused with the holder's pid instead of
interleaving rows, mixing checkpoints or deleting a live run's files. Under the lock it removes the temporaries a
killed run left behind (a half-written checkpoint is tens of MB).
"""

from __future__ import annotations

import contextlib
import csv
import io
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from pitfleet import _io
from pitfleet.errors import ConfigError

RUN_FILES = ("config.toml", "metrics.csv", "tb", "checkpoints")
"""what a run folder holds; --force removes these and nothing else"""
LOCK_NAME = ".lock"
"""the run folder's lock file (kept: it is not part of the run, and removing it would race a waiting writer)"""
CHECKPOINTS = ("last.pt", "best.pt")
METRICS = ("step", "episodes", "updates", "epsilon", "return", "tons", "loss", "q_taken", "grad_norm",
           "eval_tons", "wall_s")
"""the columns of metrics.csv"""


@dataclass
class RunFolder:
    """An open run folder: its paths and the lock held on it."""

    path: Path
    lock: _io.ExclusiveLock
    created: bool
    removed: list[Path]

    @property
    def checkpoints(self) -> Path:
        """``checkpoints/``."""
        return self.path / "checkpoints"

    @property
    def last(self) -> Path:
        """``checkpoints/last.pt``: the newest state, with the replay buffer (what --resume reads)."""
        return self.checkpoints / "last.pt"

    @property
    def best(self) -> Path:
        """``checkpoints/best.pt``: the networks of the best evaluation."""
        return self.checkpoints / "best.pt"

    @property
    def metrics(self) -> Path:
        """``metrics.csv``."""
        return self.path / "metrics.csv"


def _own_temporaries(path: Path) -> list[Path]:
    """The temporaries an interrupted atomic write of one of the run's files leaves."""
    targets = [path / "config.toml", path / "metrics.csv", *(path / "checkpoints" / n for n in CHECKPOINTS)]
    stale = []
    for target in targets:
        if target.parent.is_dir():
            stale += [p for p in target.parent.glob(f".{_io.glob_escape(target.name)}.*{_io.TEMP_SUFFIX}")
                      if p.is_file()]
    return stale


def holds_run(path: str | Path) -> bool:
    """Whether ``path`` is a folder with something in it besides the lock file and stale temporaries."""
    path = Path(path)
    if not path.is_dir():
        return False
    skip = {LOCK_NAME, *(p.name for p in _own_temporaries(path))}
    return any(p.name not in skip for p in path.iterdir())


@contextlib.contextmanager
def open_run(run_dir: str | Path, *, resume: bool, force: bool) -> Iterator[RunFolder]:
    """Open a run folder for writing, holding its lock until the ``with`` block ends.

    Args:
        run_dir: the folder (created if missing, unless resuming; its parent must exist).
        resume: continue the run there (``checkpoints/last.pt`` must exist).
        force: replace the run there (only the files a run writes, ``RUN_FILES``, are removed).

    Raises:
        ConfigError: the path is a file, its parent folder does not exist, there is nothing to resume,
            the folder holds a run and neither ``resume`` nor ``force`` is given, or it holds files a run does
            not write.
        pitfleet._io.OutputLockedError: another process holds the folder (the message names its pid).
    """
    path = Path(run_dir)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"run_dir: {path} is a file; give a folder for the run")
    if resume and not path.is_dir():
        raise ConfigError(f"run_dir: {path} has no checkpoints/last.pt to resume; drop `resume`")
    if not path.parent.is_dir():  # the run folder may be created, a missing parent is refused (a typo, likely)
        raise ConfigError(f"run_dir: folder {path.parent} does not exist; create it first (mkdir -p "
                          f"{path.parent}) or put the run into an existing folder")
    created = not path.exists()
    path.mkdir(exist_ok=True)
    lock = _io.ExclusiveLock(path / LOCK_NAME, f"run folder {path}")
    lock.acquire()  # before anything is read or removed: the folder may belong to a live run
    try:
        removed = []
        for tmp in _own_temporaries(path):  # a live writer's temporaries cannot exist: we hold the lock
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
        folder = RunFolder(path, lock, created, removed)
        if resume:
            if not folder.last.is_file():
                if holds_run(path):  # a run stopped before its first checkpoint: nothing to continue
                    raise ConfigError(f"run_dir: {path} has no checkpoints/last.pt to resume (its run stopped "
                                      "before its first checkpoint); use `force` instead to start it again")
                raise ConfigError(f"run_dir: {path} has no checkpoints/last.pt to resume; drop `resume`")
        elif holds_run(path):
            foreign = sorted(p.name for p in path.iterdir() if p.name not in (*RUN_FILES, LOCK_NAME))
            if foreign:
                # Never delete what a run did not write: --force replaces runs, not arbitrary folders.
                raise ConfigError(f"run_dir: {path} holds files that are not a pitfleet run "
                                  f"({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}); give an empty "
                                  "or new folder")
            if not force and not folder.last.is_file():
                raise ConfigError(f"run_dir: {path} already holds a run, stopped before its first checkpoint; "
                                  "use `force` to start it again")
            if not force:
                raise ConfigError(f"run_dir: {path} already holds a run; use `resume` to continue it or `force` "
                                  "to replace it")
            for name in RUN_FILES:
                target = path / name
                if target.is_dir():
                    shutil.rmtree(target)
                elif target.exists():
                    target.unlink()
        yield folder
    except BaseException:
        if created and [p.name for p in path.iterdir()] == [LOCK_NAME]:
            # a run that failed before writing anything leaves no folder behind
            (path / LOCK_NAME).unlink(missing_ok=True)
            lock.release()
            with contextlib.suppress(OSError):
                path.rmdir()
        raise
    finally:
        lock.release()


def metrics_header() -> str:
    """The first line of a new metrics.csv."""
    return ",".join(METRICS) + "\n"


def kept_metrics(path: Path, step: int) -> tuple[str, float | None]:
    """The text of metrics.csv up to the checkpoint a resume starts from, and the last kept row's ``wall_s``.

    Rows logged after ``step`` are dropped (that work is redone). A last line without its line break (a kill
    while it was written) is dropped too. A damaged row elsewhere (wrong number of fields, a value that is not a
    number, a step that does not increase) is refused: it cannot be told from the run's own rows.

    Raises:
        ConfigError: a damaged header or row (the message names the line).
    """
    if not path.is_file():
        return metrics_header(), None
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"resume: {path} is not UTF-8 text; restore the run's metrics.csv or delete it "
                          "(its rows are lost, the checkpoint is not)") from None
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines.pop()  # a partial row: the run was killed while writing it
    if not lines:
        return metrics_header(), None
    if lines[0].rstrip("\r\n") != ",".join(METRICS):
        raise ConfigError(f"resume: {path} line 1 is not the metrics header; restore the run's metrics.csv or "
                          "delete it (its rows are lost, the checkpoint is not)")
    out = io.StringIO()
    out.write(metrics_header())
    rows: list[tuple[int, str, dict[str, str]]] = []
    for number, line in enumerate(lines[1:], start=2):
        row = _parse_row(line, METRICS)
        if row is None:
            raise ConfigError(f"resume: {path} line {number} is damaged ({line.strip()[:40]!r}); delete that line "
                              "(or the file) and resume again")
        rows.append((number, line, row))
    steps = [int(row["step"]) for _, _, row in rows]
    for i in range(1, len(steps)):
        if steps[i] > steps[i - 1]:
            continue
        # Steps out of order at rows i-1 and i: the damaged one is the row whose removal restores the order
        # around it (100, 99999, 200: the middle one; 100, 200, 150, 300: the last but one).
        prev_fits = (i < 2 or steps[i - 2] < steps[i])
        this_fits = (i + 1 >= len(steps) or steps[i - 1] < steps[i + 1])
        if prev_fits != this_fits:
            bad = i - 1 if prev_fits else i
            where = f"line {rows[bad][0]} is damaged (its step is out of order: {rows[bad][1].strip()[:40]!r})"
        else:
            where = f"line {rows[i - 1][0]} or line {rows[i][0]} is damaged (their steps are out of order)"
        raise ConfigError(f"resume: {path} {where}; delete that line (or the file) and resume again")
    wall = None
    for _number, line, row in rows:
        if int(row["step"]) <= step:
            out.write(line if line.endswith("\n") else line + "\n")
            wall = float(row["wall_s"]) if row["wall_s"] else wall
    return out.getvalue(), wall


def _parse_row(line: str, names: Sequence[str]) -> dict[str, str] | None:
    """A metrics row by column, or None when it has the wrong number of fields or a non-number in it."""
    cells = next(csv.reader([line]), [])
    if len(cells) != len(names):
        return None
    for cell in cells:
        if cell == "":
            continue
        try:
            float(cell)
        except ValueError:
            return None
    if not cells[0].isdigit():
        return None
    return dict(zip(names, cells, strict=True))


__all__ = ["METRICS", "RUN_FILES", "RunFolder", "holds_run", "kept_metrics", "metrics_header", "open_run"]
