"""Result rows kept as they come: one JSON line per finished row, one writer per file, resumable.

A long run (``pitfleet evaluate``; the cells of a reproduction) hands each finished row to a :class:`RowFile`,
which appends it to its file as one whole JSON line at once, so a kill loses only the rows still running. Every row
carries a ``grid`` field, the settings of the run that wrote it (those that change a row's values or the set of
rows: shift length, fleet size, which policies and mines and their files' contents, test sets, seeds), so a
resumed run can tell whether a file holds rows of the same run. Rows are identified by their *key fields* (e.g.
policy, mine, test set, seed): a resumed run runs only the keys the file lacks.

The file is held by an :class:`~pitfleet._io.ExclusiveLock` on ``.<name>.lock`` beside it while a run writes it,
so a second run on the same file is refused naming the first one's pid.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from pitfleet._io import ExclusiveLock, atomic_write_text, remove_stale_temporaries
from pitfleet.errors import PitfleetError, one_line

Key = tuple[Any, ...]
"""a row's values of the key fields, in the order of the key fields"""

FSYNC_INTERVAL_S = 1.0
"""rows are flushed to the OS at once and synced to disk at most this often (and when the file is closed)"""

_SCALARS = (str, int, float, bool, type(None))


def grid_record(grid: Mapping[str, Any]) -> dict[str, Any]:
    """The ``grid`` field every row carries: scalar settings as they are, the others as a short hash.

    Args:
        grid: setting name -> JSON-ready value (lists and mappings are hashed, so a row stays short).

    Returns:
        A mapping that compares equal for two runs exactly when their settings are equal.
    """
    record: dict[str, Any] = {}
    for name, value in grid.items():
        if isinstance(value, _SCALARS) and not (isinstance(value, str) and len(value) > 64):
            record[name] = value
        else:
            text = json.dumps(value, sort_keys=True, separators=(",", ":"))
            record[name] = "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:16]
    return record


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes (hex), to record which contents a row was computed from."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_jsonl(path: str | os.PathLike[str], what: str, *, fix: str = "remove that line",
               complete: bool = False, label: str | None = None) -> list[dict[str, Any]]:
    """The rows of a JSON-lines file, for reading only (reports); no lock, no grid check.

    Args:
        path: the file; a missing file has no rows (unless ``complete``).
        what: how messages name the reader, e.g. ``"report"``.
        fix: what a message about a damaged line tells the user to do.
        complete: the file must exist, hold a row and end with a newline (committed rows); otherwise a last line
            without its newline is one a live or killed writer left unfinished, and is left out.
        label: how messages name the file (default: its path).

    Raises:
        PitfleetError: a line that is not a JSON object (naming the file and line), or an incomplete file.
    """
    file = Path(path)
    name = label or str(file)
    if not file.is_file():
        if complete:
            raise PitfleetError(f"{what}: {name} is missing or not a file; commit the rows it names, or fix the path")
        return []
    data = file.read_bytes()
    end = data.rfind(b"\n") + 1
    if complete and end < len(data.rstrip(b" \t\r\n")):
        raise PitfleetError(f"{what}: the last line of {name} has no newline (a write cut off?); {fix}")
    rows = []
    for number, line in enumerate(data[:end].split(b"\n"), 1):
        if line.strip():
            try:
                row = json.loads(line)
            except ValueError:
                raise PitfleetError(f"{what}: line {number} of {name} is not JSON; {fix}") from None
            if not isinstance(row, dict):
                raise PitfleetError(f"{what}: line {number} of {name} is not a JSON object; {fix}")
            rows.append(row)
    if complete and not rows:
        raise PitfleetError(f"{what}: {name} holds no rows; commit its rows, or fix the path")
    return rows


def _stderr_note(message: str) -> None:
    print(f"pitfleet: {one_line(message)}", file=sys.stderr)


class RowFile:
    """A JSON-lines file of result rows written one row at a time, by one process, resumable.

    Use as a context manager: entering takes the lock and reads (``resume``) or replaces (``force``) an existing
    file; :meth:`write` appends a finished row; :meth:`finish` rewrites the complete file in a given key order
    (so a run's final file does not depend on worker count or interruptions); leaving syncs and releases.

    Args:
        path: the file (``.jsonl``); its folder must exist.
        key_fields: the fields that identify a row, e.g. ``("policy", "mine", "test_set", "seed")``.
        grid: the run's settings (see :func:`grid_record`); every row written carries them as ``grid`` and a
            resumed file must hold rows of the same settings only.
        resume: keep the rows an existing file holds (see :attr:`rows`); a missing file starts empty.
        force: replace an existing file.
        extra: fields added to every row written (e.g. the code revision).
        what: how messages name the file's flag, e.g. ``"--json"``.
        note: receives one-line notes (a dropped partial line); default: printed on stderr.
        fsync_interval_s: the longest time between syncs to disk.

    Raises:
        PitfleetError: (on entering) the file exists and neither ``resume`` nor ``force`` is given; it holds rows
            of another grid, or a damaged line other than a partial last one; its folder is missing.
        OutputLockedError: another process writes the file.
    """

    def __init__(self, path: str | os.PathLike[str], key_fields: Sequence[str], grid: Mapping[str, Any], *,
                 resume: bool = False, force: bool = False, extra: Mapping[str, Any] | None = None,
                 what: str = "rows", note: Callable[[str], None] | None = None,
                 fsync_interval_s: float = FSYNC_INTERVAL_S) -> None:
        if resume and force:
            raise PitfleetError(f"{what}: resume or replace the file, not both")
        if not key_fields:
            raise ValueError("a RowFile needs at least one key field")
        self.path = Path(path)
        self.file = self.path.resolve()
        """the file the rows go to: ``path`` with every symbolic link resolved, so the lock, the appends and the
        final rewrite all act on one file however it is named (a link stays a link)"""
        self.key_fields = tuple(key_fields)
        self.grid = grid_record(grid)
        self.resume = resume
        self.force = force
        self.extra = dict(extra or {})
        self.what = what
        self.note = note or _stderr_note
        self.fsync_interval_s = fsync_interval_s
        self.lock_path = self.file.parent / f".{self.file.name}.lock"
        self.rows: dict[Key, dict[str, Any]] = {}
        """every row of the file, by key, in file order: those resumed, then those written"""
        self.resumed = 0
        """how many rows came from the existing file"""
        self._lock = ExclusiveLock(self.lock_path, f"{what} {self.path}")
        self._fd: int | None = None
        self._synced = time.monotonic()
        self._dirty = False

    # -- opening ---------------------------------------------------------------------------------------------------

    def __enter__(self) -> RowFile:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def open(self) -> RowFile:
        """Take the lock, then read, replace or refuse an existing file (see the class)."""
        if not self.path.parent.is_dir():
            raise PitfleetError(f"{self.what}: folder {self.path.parent} does not exist; create it first")
        if self.path.is_dir():
            raise PitfleetError(f"{self.what}: {self.path} is a folder; give a file path")
        self._lock.acquire()
        try:
            remove_stale_temporaries(self.file)  # of an interrupted finish(), under the lock
            if self.file.exists():
                if self.force:
                    self.file.unlink()
                elif self.resume:
                    self._load()
                else:
                    raise PitfleetError(f"{self.what}: {self.path} exists; pass `resume` to run only the rows it "
                                        "lacks, or `force` to replace it")
        except BaseException:
            self._lock.release()
            raise
        return self

    def _load(self) -> None:
        data = self.file.read_bytes()
        end = data.rfind(b"\n") + 1  # a last line without its newline was cut off by a kill mid-write
        lines = data[:end].split(b"\n")[:-1]
        rows: dict[Key, dict[str, Any]] = {}
        where: dict[Key, int] = {}
        for number, raw in enumerate(lines, 1):
            if not raw.strip():
                continue
            row = self._parse(raw, number)
            key = self.key(row)
            if key in rows:
                raise self._damaged(number, f"it repeats the row of line {where[key]}")
            rows[key], where[key] = row, number
        # Only now, with every line read and checked, is the file changed.
        if end < len(data):
            os.truncate(self.file, end)
            self.note(f"{self.what}: dropped a partial last line of {self.path} (a write cut off by a kill); "
                      "its row runs again")
        self.rows = rows
        self.resumed = len(rows)

    def _parse(self, raw: bytes, number: int) -> dict[str, Any]:
        try:
            row = json.loads(raw)
        except ValueError:  # UnicodeDecodeError included
            raise self._damaged(number, "not JSON") from None
        if not isinstance(row, dict):
            raise self._damaged(number, "not a JSON object")
        missing = [field for field in self.key_fields if field not in row]
        if missing:
            raise self._damaged(number, f"no {', '.join(missing)}")
        if "grid" not in row:
            raise PitfleetError(f"{self.what}: {self.path} was not written by a resumable run (line {number} has no "
                                "grid field); pass `force` to replace it, or write to another file")
        if row["grid"] != self.grid:
            raise PitfleetError(f"{self.what}: {self.path} holds rows of another grid ({self._difference(row['grid'])}"
                                "); resume with the same settings, pass `force` to replace it, or write to another "
                                "file")
        return row

    def _damaged(self, number: int, why: str) -> PitfleetError:
        return PitfleetError(f"{self.what}: line {number} of {self.path} is not a row ({why}); remove that line, "
                             "or pass `force` to start over")

    def _difference(self, theirs: Any) -> str:
        if not isinstance(theirs, dict):
            return "its grid field is not a mapping"
        parts = []
        for name in sorted(set(theirs) | set(self.grid), key=lambda n: (n not in self.grid, n)):
            if theirs.get(name, None) == self.grid.get(name, None) and (name in theirs) == (name in self.grid):
                continue
            if name not in theirs or name not in self.grid:
                parts.append(f"{name} set only {'here' if name in self.grid else 'in the file'}")
            elif isinstance(self.grid[name], str) and self.grid[name].startswith("sha256:"):
                parts.append(f"{name} differ")
            else:
                parts.append(f"{name} {theirs[name]!r} in the file, {self.grid[name]!r} here")
        return "; ".join(parts) or "unknown difference"

    # -- rows ------------------------------------------------------------------------------------------------------

    def key(self, row: Mapping[str, Any]) -> Key:
        """A row's key: its values of the key fields (scalars)."""
        values = tuple(row[field] for field in self.key_fields)
        if not all(isinstance(value, _SCALARS) for value in values):
            raise PitfleetError(f"{self.what}: a row of {self.path} has a key field that is not a number or text "
                                f"({dict(zip(self.key_fields, values, strict=True))}); pass `force` to start over")
        return values

    def __contains__(self, key: object) -> bool:
        return key in self.rows

    def write(self, row: Mapping[str, Any]) -> dict[str, Any]:
        """Append a finished row as one whole line (flushed to the OS now, synced to disk now and then).

        Returns:
            The row as written: ``row`` with :attr:`extra` and ``grid`` added.
        """
        out = {**row, **self.extra, "grid": self.grid}
        key = self.key(out)
        if key in self.rows:
            raise ValueError(f"row {key} is already in {self.path}")
        line = memoryview((json.dumps(out) + "\n").encode())
        if self._fd is None:
            self._fd = os.open(self.file, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o666)
        while line:  # one write() for a line: only a full disk writes less
            line = line[os.write(self._fd, line):]
        self.rows[key] = out
        self._dirty = True
        if time.monotonic() - self._synced >= self.fsync_interval_s:
            self.sync()
        return out

    def sync(self) -> None:
        """Sync the rows written so far to disk."""
        if self._fd is not None and self._dirty:
            os.fsync(self._fd)
            self._dirty = False
        self._synced = time.monotonic()

    def finish(self, order: Iterable[Key]) -> None:
        """Rewrite the file atomically with its rows in ``order`` (which must name every row, once).

        A complete run's file then reads the same whatever the worker count and however often it was resumed.
        """
        keys = list(order)
        if len(keys) != len(self.rows) or set(keys) != set(self.rows):
            raise ValueError("finish() needs every row's key exactly once")
        if keys == list(self.rows) and self.file.exists():
            self.sync()  # already in order
            return
        self._close_fd()
        atomic_write_text(self.file, "".join(json.dumps(self.rows[key]) + "\n" for key in keys))
        self.rows = {key: self.rows[key] for key in keys}

    def held_files(self) -> list[Path]:
        """The files this object holds open (the lock file, the rows file): a forked child must close them."""
        return [p for p in (self.lock_path, self.file) if p.exists()]

    def _close_fd(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                if self._dirty:
                    os.fsync(fd)
            finally:
                self._dirty = False
                os.close(fd)

    def close(self) -> None:
        """Sync and close the file, release the lock (idempotent)."""
        try:
            self._close_fd()
        finally:
            self._lock.release()
