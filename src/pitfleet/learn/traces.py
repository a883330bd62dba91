"""Shift traces: what a greedy shift did, so a later evaluation can replay it instead of asking an expensive
suggesting dispatcher (``rollout`` costs seconds a shift) again.

A trace holds the (steps, n) actions the agents took and, in call order, what the env's suggesting dispatcher
answered. A policy that takes the same actions on the same seeded shift of the same mine and env settings sees
the same states, so the dispatcher would give the same answers: the trace stands in for it until the first
action that differs (:meth:`pitfleet.learn.runner.Runner.evaluate`,
:meth:`pitfleet.learn.policy.LearnedPolicy.run_episode`). The simulation itself always runs: only the
dispatcher's answers are reused, and the result is the one the dispatcher would give.

Traces are named by :func:`trace_name`: a digest of everything the answers depend on (the mine, the env
settings, the dispatcher's name and settings, the simulator's and dispatchers' source code) and the shift's
seed. :class:`TraceStore` keeps them as JSON files in a folder, so the runs of a study and the evaluation of
their checkpoints share them; a file that does not parse as a trace is ignored (never executed: JSON only).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import importlib.metadata
import inspect
import json
import platform
import sys
import uuid
import weakref
from collections.abc import Iterator, MutableMapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pitfleet._io import atomic_write_text
from pitfleet.sim.dispatcher import Dispatcher
from pitfleet.sim.state import Decision
from pitfleet.sim.view import SimView

TRACE_FORMAT = "pitfleet-shift-trace-1"
MAX_TRACE_BYTES = 64 * 1024 * 1024
"""largest trace file :class:`TraceStore` reads (an 8-hour shift's is well under 1 MB)"""
MAX_TRACED_SHIFTS = 240
"""most shifts one evaluation keeps traces of in memory; a larger grid is played the ordinary way"""
MAX_TRACED_HOURS = 24.0
"""longest shift a trace is kept of; longer ones are played the ordinary way"""

Calls = list[tuple[tuple[int, ...], dict[int, Decision]]]


@dataclass
class ShiftTrace:
    """One greedy shift: the (steps, n) actions taken and the suggesting dispatcher's answers, in call order
    (``(trucks asked, decisions)`` per call)."""

    actions: np.ndarray
    calls: Calls

    def to_json(self, name: str) -> str:
        """The trace as JSON text, under ``name`` (:func:`trace_name`)."""
        calls = [[list(trucks), [[int(i), d.site, int(d.route), list(d.cell) if d.cell is not None else None]
                                 for i, d in decisions.items()]] for trucks, decisions in self.calls]
        return json.dumps({"format": TRACE_FORMAT, "name": name, "actions": self.actions.astype(int).tolist(),
                           "calls": calls}, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str, name: str) -> ShiftTrace | None:
        """The trace of ``to_json``'s text, or None when the text is not a trace named ``name`` (or holds what
        no shift records: an action or truck outside 0..32767 or not a whole number, an answer for a truck the
        call did not ask, two answers for one truck)."""
        try:
            data = json.loads(text)
            if not isinstance(data, dict) or data.get("format") != TRACE_FORMAT or data.get("name") != name:
                return None
            rows = data["actions"]
            if not (isinstance(rows, list) and all(isinstance(row, list) and all(map(_index, row)) for row in rows)):
                return None
            actions = np.asarray(rows, dtype=np.int64)
            if actions.ndim != 2:
                return None
            calls: Calls = []
            for trucks, decisions in data["calls"]:
                if not (isinstance(trucks, list) and all(map(_index, trucks)) and isinstance(decisions, list)):
                    return None
                parsed = {}
                for i, site, route, cell in decisions:
                    if not (_index(i) and i in trucks and i not in parsed and _index(route)
                            and (site is None or isinstance(site, str))
                            and (cell is None or (isinstance(cell, list) and len(cell) == 2
                                                  and all(type(c) is int and abs(c) <= 32767 for c in cell)))):
                        return None
                    parsed[i] = Decision(site, route, tuple(cell) if cell is not None else None)
                calls.append((tuple(trucks), parsed))
        except (ValueError, TypeError, KeyError, OverflowError, RecursionError):
            return None
        return cls(actions.astype(np.int16), calls)


def _index(value: Any) -> bool:
    """Whether a trace's number is a whole number in 0..32767 (an action, a truck, a route)."""
    return type(value) is int and 0 <= value <= 32767


class Diverged(Exception):
    """A replayed shift left its trace (an action or a dispatcher call the trace does not hold)."""


class Recorder:
    """Stands in for an env's suggesting dispatcher: passes every call on and keeps its answers."""

    def __init__(self, inner: Dispatcher) -> None:
        self.inner, self.name = inner, inner.name
        self.calls: Calls = []

    def reset(self, rng: np.random.Generator) -> None:
        """Resets the dispatcher and forgets the answers."""
        self.inner.reset(rng)
        self.calls = []

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """The dispatcher's answer, kept."""
        out = self.inner.decide(view, trucks)
        self.calls.append((tuple(trucks), dict(out)))
        return out


class Replayer:
    """Stands in for an env's suggesting dispatcher with a trace's answers, in order (nothing is asked of the
    dispatcher itself); a call for other trucks than the trace's, or past its end, raises :class:`Diverged`."""

    def __init__(self, calls: Calls) -> None:
        self.calls, self.next, self.name = calls, 0, "replay"

    def reset(self, rng: np.random.Generator) -> None:
        """Back to the trace's first answer."""
        self.next = 0

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """The trace's next answer."""
        if self.next >= len(self.calls) or self.calls[self.next][0] != tuple(trucks):
            raise Diverged
        self.next += 1
        return dict(self.calls[self.next - 1][1])


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """A digest of the code a shift's course depends on (the simulator, the env, the mines and the dispatchers,
    and the versions of Python, numpy, which draws the shift's random numbers, and scipy, which solves
    ``lp_dispatch``'s LP): a trace of other code is never replayed."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in [root / "_lru.py"] + [p for package in ("sim", "env", "mine", "dispatch")
                                      for p in sorted((root / package).rglob("*.py"))]:
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    try:
        scipy = importlib.metadata.version("scipy")
    except importlib.metadata.PackageNotFoundError:
        scipy = "none"
    digest.update(f"python {sys.version} {platform.machine()} numpy {np.__version__} scipy {scipy}".encode())
    return digest.hexdigest()


class _Unnamed(Exception):
    """A dispatcher setting :func:`trace_name` cannot name."""


def _plain(value: Any) -> Any:
    """A setting as plain data (numbers, strings and containers of them, dataclasses by their fields)."""
    if value is None or isinstance(value, bool | int | float | str | enum.Enum):
        return repr(value)
    if isinstance(value, tuple | list):
        return [type(value).__name__, [_plain(v) for v in value]]
    if isinstance(value, set | frozenset):
        return ["set", sorted(repr(_plain(v)) for v in value)]
    if isinstance(value, dict):
        return ["dict", sorted((repr(_plain(k)), repr(_plain(v))) for k, v in value.items())]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return [_class_name(type(value)), [(f.name, _plain(getattr(value, f.name))) for f in dataclasses.fields(value)]]
    raise _Unnamed(type(value).__name__)


def _class_name(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


@functools.lru_cache(maxsize=64)
def _module_digest(module: str) -> str:
    """The digest of a module's source file outside the packages :func:`source_digest` covers ("" inside)."""
    if module.split(".")[:2] in (["pitfleet", p] for p in ("sim", "env", "mine", "dispatch")):
        return ""
    try:
        path = inspect.getsourcefile(sys.modules[module])
        if path is None:
            raise _Unnamed(module)
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except (KeyError, TypeError, OSError) as err:
        raise _Unnamed(module) from err


def _dispatcher(dispatcher: Any) -> dict[str, Any] | None:
    """What names a dispatcher: its class and that class's source file, its name, and its settings (the public
    attributes of it and of its class, as plain data); None when a setting is not plain data (another
    dispatcher it wraps, a policy, a generator): such a dispatcher's traces are not shared."""
    cls = type(dispatcher)
    settings: dict[str, Any] = {}
    try:
        for klass in reversed(cls.__mro__[:-1]):
            settings.update({k: v for k, v in vars(klass).items() if not k.startswith("_")
                             and not callable(v) and not isinstance(v, property | classmethod | staticmethod)})
        settings.update({k: v for k, v in vars(dispatcher).items() if not k.startswith("_")})
        return {"class": _class_name(cls), "code": _module_digest(cls.__module__),
                "name": str(getattr(dispatcher, "name", cls.__name__)),
                "settings": {k: _plain(v) for k, v in sorted(settings.items())}}
    except (_Unnamed, TypeError):
        return None


_ENV_KEYS: weakref.WeakKeyDictionary[Any, tuple[Any, str, str]] = weakref.WeakKeyDictionary()
"""per env (held weakly, so an env that goes frees its entry): its dispatcher when named, its mines' digest and
the token that names the traces of a dispatcher with settings that are not plain data"""


def trace_name(env: Any, seed: int) -> str:
    """The name of the trace of shift ``seed`` on ``env`` (a ``MineDispatchEnv`` with a suggesting dispatcher):
    a digest of its mine, its settings, its dispatcher's class, name and settings and the source code, and the
    seed. A dispatcher with a setting that is not plain data gets a name of its own while it is the env's: its
    shifts replay in that env's later evaluations, never in another's."""
    from pitfleet.mine.files import dumps_mine

    suggest = env.suggest
    inner = suggest.inner if isinstance(suggest, Recorder) else suggest
    cached = _ENV_KEYS.get(env)  # (dispatcher, mines' digest, unnamed token): the mines' text is slow to make
    if cached is None or cached[0] is not inner:
        mines = hashlib.sha256(json.dumps([dumps_mine(m) for m in env.mines]).encode()).hexdigest()
        cached = _ENV_KEYS[env] = (inner, mines, f"unnamed-{uuid.uuid4().hex}")
    named = _dispatcher(inner)  # every time: a setting changed in place names other traces
    parts = {"mines": cached[1], "config": asdict(env.config), "suggest": named if named is not None else cached[2],
             "source": source_digest()}
    key = hashlib.sha256(json.dumps(parts, sort_keys=True, default=repr).encode()).hexdigest()[:24]
    return f"{key}-{int(seed)}"


class TraceStore(MutableMapping[str, ShiftTrace]):
    """Traces by name, in memory and, with a folder, as one JSON file each (written atomically; a file that
    is not a trace of its name reads as missing). Any trace of a name is as good as another, so concurrent
    writers of one folder need no lock.

    Args:
        folder: where the files go (created when the first is written); None keeps them in memory only.
    """

    def __init__(self, folder: str | Path | None = None) -> None:
        self.folder = Path(folder) if folder is not None else None
        self._memory: dict[str, ShiftTrace] = {}
        self.write_errors = 0
        """writes and removals the folder refused (the traces stay in memory; nothing else changes)"""

    def _path(self, name: str) -> Path:
        assert self.folder is not None
        return self.folder / f"{name}.json"

    def __getitem__(self, name: str) -> ShiftTrace:
        if name in self._memory:
            return self._memory[name]
        if self.folder is not None:
            from pitfleet.mine.files import FileRefusedError, read_bounded_text

            try:
                trace = ShiftTrace.from_json(read_bounded_text(self._path(name), MAX_TRACE_BYTES), name)
            except (OSError, FileRefusedError, UnicodeDecodeError):
                trace = None
            if trace is not None:
                self._memory[name] = trace
                return trace
        raise KeyError(name)

    def __contains__(self, name: object) -> bool:
        if not isinstance(name, str):
            return False
        try:
            self[name]
        except KeyError:
            return False
        return True

    def __setitem__(self, name: str, trace: ShiftTrace) -> None:
        self._memory[name] = trace
        if self.folder is not None:
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
                atomic_write_text(self._path(name), trace.to_json(name))
            except OSError:  # a cache: a folder it cannot write keeps the trace in memory, results unchanged
                self.write_errors += 1

    def __delitem__(self, name: str) -> None:
        found = self._memory.pop(name, None) is not None
        if self.folder is not None and self._path(name).is_file():
            try:
                self._path(name).unlink(missing_ok=True)
            except OSError:
                self.write_errors += 1
            found = True
        if not found:
            raise KeyError(name)

    def __iter__(self) -> Iterator[str]:
        names = set(self._memory)
        if self.folder is not None and self.folder.is_dir():
            names |= {p.stem for p in self.folder.glob("*.json")}
        return iter(sorted(names))

    def __len__(self) -> int:
        return sum(1 for _ in self)
