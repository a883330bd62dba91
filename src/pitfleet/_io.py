"""Files a user keeps: atomic writes and one writer per output.

Every file pitfleet writes for a user goes through :func:`atomic_write_text` or :func:`atomic_write_bytes` (a
temporary file in the same folder, flushed, then renamed over the target, so a reader never sees half a file and
a kill leaves the old file whole), and every output that a command appends to or fills over time (a run folder,
an evaluation's rows) is held by :class:`ExclusiveLock` while the command runs, so a second command on the same
output is refused with the holder's pid instead of interleaving its writes.

The lock is an advisory ``flock`` on a small lock file: the kernel releases it when the holding process exits,
``kill -9`` included, so a crash never leaves a stale lock behind (the file itself stays, harmlessly). Child
processes that inherit the descriptor (``fork``) keep the lock alive while they live: a parent whose workers must
not outlive it has to stop them (see ``experiments``).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from pitfleet.errors import PitfleetError

TEMP_SUFFIX = ".tmp"
"""suffix of the temporary files the atomic writers create (``.<name>.<random>.tmp`` beside the target)"""


class OutputLockedError(PitfleetError, RuntimeError):
    """Another live process holds the lock on an output (``holder``: its pid, when the lock file says)."""

    holder: int | None = None


def _user_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes | Callable[[BinaryIO], object], *,
                       private: bool = False) -> None:
    """Write a file atomically: a temporary file in the same folder, flushed and synced, then a rename.

    Args:
        path: the target; its folder must exist (the caller decides whether to create it).
        data: the whole content, or a function that writes it to the file it is given (so a large file, e.g. a
            checkpoint, need not be held in memory whole first).
        private: keep the file readable by its owner only (0600); otherwise it gets the permissions of any
            file the user creates (0666 less the umask).

    On any failure the temporary file is removed and the target is left as it was.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            if callable(data):
                data(handle)
            else:
                handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        # mkstemp creates the file private (0600); widen it unless asked not to.
        os.chmod(tmp, 0o600 if private else _user_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str, *, private: bool = False) -> None:
    """Write a UTF-8 text file atomically (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode("utf-8"), private=private)


def remove_stale_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries an interrupted atomic write of ``path`` left beside it.

    Only files named the way :func:`atomic_write_bytes` names them for this target are touched. Call it only
    while holding the output's lock, so no live writer's temporary is removed.

    Returns:
        The paths removed.
    """
    path = Path(path)
    removed = []
    for tmp in path.parent.glob(f".{glob_escape(path.name)}.*{TEMP_SUFFIX}"):
        if tmp.is_file():
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def glob_escape(name: str) -> str:
    """``name`` with glob wildcards escaped, for ``Path.glob``."""
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


class ExclusiveLock:
    """One writer per output: an exclusive, non-blocking ``flock`` on ``lock_path``.

    Use as a context manager. The lock file holds the holder's pid, so a refused second writer can say who
    holds it. Re-entrant use from the same object is an error; a second process (or a second lock object on the
    same file in this process) is refused.

    Args:
        lock_path: the lock file (created if missing; its folder must exist).
        what: how the error names the output, e.g. ``"run folder runs/x"``.
    """

    def __init__(self, lock_path: str | os.PathLike[str], what: str) -> None:
        self.lock_path = Path(lock_path)
        self.what = what
        self._fd: int | None = None

    def acquire(self) -> ExclusiveLock:
        """Take the lock or raise :class:`OutputLockedError` naming the holder's pid."""
        if self._fd is not None:
            raise RuntimeError(f"{self.what}: lock already held by this object")
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_pid(fd)
            os.close(fd)
            who = f"pid {holder}" if holder else "another process"
            error = OutputLockedError(f"{self.what} is in use by {who}; wait for it to finish or stop it, "
                                      "then run again")
            error.holder = holder
            raise error from None
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Release the lock (idempotent)."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
        os.close(fd)  # closing the descriptor releases the flock

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def __enter__(self) -> ExclusiveLock:
        return self.acquire()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def save_png(figure: Any, path: str | os.PathLike[str], **savefig_kwargs: Any) -> Path:
    """Write a matplotlib figure as a PNG atomically (see :func:`atomic_write_bytes`) and close the figure.

    The figure is rendered in memory first, so a failure while drawing leaves no temporary file and the old file
    (if any) as it was.

    Args:
        figure: a ``matplotlib.figure.Figure``.
        path: the target; its folder must exist.
        **savefig_kwargs: passed to ``figure.savefig`` (e.g. ``dpi``); the format is always PNG.

    Returns:
        The path written.
    """
    import io

    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    try:
        figure.savefig(buffer, **{**savefig_kwargs, "format": "png"})
    finally:
        plt.close(figure)
    atomic_write_bytes(path, buffer.getvalue())
    return Path(path)


def git_revision(where: str | os.PathLike[str] | None = None) -> str:
    """The short git revision of the checkout that holds ``where``, with ``+dirty`` if tracked files changed.

    Args:
        where: a folder inside the checkout (default: this package's folder, i.e. the checkout pitfleet runs from).

    Returns:
        e.g. ``abc1234`` or ``abc1234+dirty``; ``unknown`` outside a git checkout or without git.
    """
    folder = Path(where) if where is not None else Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=folder, capture_output=True, text=True,
                             check=True, timeout=5).stdout.strip()
        if not rev:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=folder,
                               capture_output=True, text=True, check=True, timeout=5).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
