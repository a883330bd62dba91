"""The service's embedded database: append-only logs of events, decisions, fleets and modes (SQLite, WAL).

Every acknowledged request is committed before its answer leaves the service, so after ``kill -9`` and a
restart the fleet state is rebuilt from the logs and no acknowledged event or decision is missing. Rows are
never updated or deleted: triggers refuse it.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pitfleet.errors import PitfleetError

SCHEMA_VERSION = 1

_TABLES = ("events", "decisions", "fleets", "modes")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY, stream TEXT NOT NULL, seq INTEGER NOT NULL, time_s REAL NOT NULL,
    body TEXT NOT NULL, received REAL NOT NULL, UNIQUE (stream, seq));
CREATE TABLE IF NOT EXISTS decisions (
    id INTEGER PRIMARY KEY, truck_id TEXT NOT NULL, idem_key TEXT UNIQUE, request_hash TEXT,
    body TEXT NOT NULL, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS fleets (
    id INTEGER PRIMARY KEY, after_event INTEGER NOT NULL, body TEXT NOT NULL, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS modes (id INTEGER PRIMARY KEY, mode TEXT NOT NULL, created REAL NOT NULL);
"""


def _mine_flags(name: str) -> str:
    """The ``serve`` flags that name a mine: a preset's ``moderate-5`` is ``--mine moderate --test-set 5``."""
    import re

    match = re.fullmatch(r"(simple|moderate|difficult)-(\d+)", name)
    if match is None:
        return f"the mine file of {name} (--mine)"
    test_set = "" if match[2] == "1" else f" --test-set {match[2]}"
    return f"--mine {match[1]}{test_set}"


class StoreError(PitfleetError):
    """The database cannot be opened or is not a pitfleet service database."""


class Store:
    """The append-only logs of one service.

    Args:
        path: the SQLite file (created if missing); ``:memory:`` for a throwaway store (tests).
        synchronous: SQLite's ``synchronous`` setting: ``FULL`` (default: a commit survives a power cut) or
            ``NORMAL`` (survives a crash of the service, ``kill -9`` included, but not of the machine).
        mine: ``(name, digest)`` of the mine the logs are of (see :func:`pitfleet.serve.state.mine_identity`):
            recorded when the database is created, and a database of another mine is refused; None: unchecked.
    """

    def __init__(self, path: str | Path, synchronous: str = "FULL", mine: tuple[str, str] | None = None) -> None:
        self.path = str(path)
        if synchronous not in ("FULL", "NORMAL"):
            raise StoreError(f"db_sync: must be FULL or NORMAL, got {synchronous!r}")
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute(f"PRAGMA synchronous={synchronous}")
            self.db.execute("PRAGMA busy_timeout=5000")
            self.db.executescript(_SCHEMA)
            for table in _TABLES:
                for op in ("UPDATE", "DELETE"):
                    self.db.execute(
                        f"CREATE TRIGGER IF NOT EXISTS {table}_no_{op.lower()} BEFORE {op} ON {table} "
                        f"BEGIN SELECT RAISE(ABORT, '{table} is append-only'); END")
            row = self.db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
            if row is None:
                self.db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
            elif row[0] != str(SCHEMA_VERSION):
                raise StoreError(f"db: {self.path} has schema {row[0]}, this pitfleet reads {SCHEMA_VERSION}; "
                                 "give a new --db file")
            if mine is not None:
                self._check_mine(*mine)
            # reads go through a connection of their own: they see committed rows only, and never join the
            # writer thread's transaction
            self.read = self.db if self.path == ":memory:" else sqlite3.connect(
                self.path, isolation_level=None, check_same_thread=False)
        except sqlite3.DatabaseError as err:
            raise StoreError(f"db: {self.path} cannot be used as the service database ({err}); "
                             "give a new --db file or fix its permissions") from None

    def _check_mine(self, name: str, digest: str) -> None:
        rows = dict(self.db.execute("SELECT key, value FROM meta WHERE key IN ('mine_name', 'mine_digest')"))
        if not rows:
            if self.db.execute("SELECT 1 FROM fleets LIMIT 1").fetchone() is not None:
                raise StoreError(f"--db: {self.path} holds logs of an unrecorded mine (written by an older pitfleet); "
                                 "give another --db")
            self.db.executemany("INSERT INTO meta VALUES (?, ?)", [("mine_name", name), ("mine_digest", digest)])
            return
        if rows.get("mine_name") != name or rows.get("mine_digest") != digest:
            held = rows.get("mine_name", "?")
            other = "" if held != name else f" (digest {rows.get('mine_digest', '?')[:12]}, not {digest[:12]}: " \
                "its content changed)"
            raise StoreError(f"--db: {self.path} holds the logs of mine {held}{other}; serve {_mine_flags(held)} "
                             "or give another --db")

    def close(self) -> None:
        """Close the database (every acknowledged row is already committed)."""
        if self.read is not self.db:
            self.read.close()
        self.db.close()

    # --- writes: each is one transaction, committed before the caller answers --------------------------
    def append_events(self, rows: list[tuple[str, int, float, dict[str, Any]]]) -> None:
        """Append events ``(stream, seq, time_s, body)`` in one transaction."""
        now = time.time()
        with self._transaction():
            self.db.executemany("INSERT INTO events (stream, seq, time_s, body, received) VALUES (?, ?, ?, ?, ?)",
                                [(s, q, t, json.dumps(b, separators=(",", ":")), now) for s, q, t, b in rows])

    def append_decision(self, truck_id: str, body: dict[str, Any], idem_key: str | None = None,
                        request_hash: str | None = None) -> int:
        """Append a decision; returns its id (the body's ``decision_id`` is set to it)."""
        with self._transaction():
            cursor = self.db.execute("SELECT COALESCE(MAX(id), 0) + 1 FROM decisions")
            decision_id = int(cursor.fetchone()[0])
            body["decision_id"] = decision_id
            self.db.execute("INSERT INTO decisions (id, truck_id, idem_key, request_hash, body, created) "
                            "VALUES (?, ?, ?, ?, ?, ?)", (decision_id, truck_id, idem_key, request_hash,
                                                          json.dumps(body, separators=(",", ":")), time.time()))
        return decision_id

    def append_fleet(self, body: dict[str, Any]) -> int:
        """Append a fleet registration (the latest one is the fleet; events before it no longer count); its id."""
        with self._transaction():
            after = int(self.db.execute("SELECT COALESCE(MAX(id), 0) FROM events").fetchone()[0])
            cursor = self.db.execute("INSERT INTO fleets (after_event, body, created) VALUES (?, ?, ?)",
                                     (after, json.dumps(body), time.time()))
            return int(cursor.lastrowid or 0)

    def append_mode(self, mode: str) -> None:
        """Append a mode change (the latest one is the mode)."""
        with self._transaction():
            self.db.execute("INSERT INTO modes (mode, created) VALUES (?, ?)", (mode, time.time()))

    def _transaction(self) -> Any:
        return _Transaction(self.db)

    # --- reads -----------------------------------------------------------------------------------------
    def has_event(self, stream: str, seq: int) -> bool:
        """Whether an event of ``stream`` with this sequence number is in the log."""
        row = self.read.execute("SELECT 1 FROM events WHERE stream=? AND seq=?", (stream, seq)).fetchone()
        return row is not None

    def last_seqs(self) -> dict[str, int]:
        """The highest sequence number logged per stream."""
        return {s: int(q) for s, q in self.read.execute("SELECT stream, MAX(seq) FROM events GROUP BY stream")}

    def events_since(self, fleet_id: int) -> Iterator[dict[str, Any]]:
        """Every event logged after fleet registration ``fleet_id``, in the order received."""
        row = self.read.execute("SELECT after_event FROM fleets WHERE id=?", (fleet_id,)).fetchone()
        start = int(row[0]) if row else 0
        for (body,) in self.read.execute("SELECT body FROM events WHERE id > ? ORDER BY id", (start,)).fetchall():
            yield json.loads(body)

    def latest_fleet(self) -> tuple[int, dict[str, Any]] | None:
        """(id, body) of the latest fleet registration, or None."""
        row = self.read.execute("SELECT id, body FROM fleets ORDER BY id DESC LIMIT 1").fetchone()
        return None if row is None else (int(row[0]), json.loads(row[1]))

    def latest_mode(self) -> str | None:
        """The latest mode set, or None."""
        row = self.read.execute("SELECT mode FROM modes ORDER BY id DESC LIMIT 1").fetchone()
        return None if row is None else str(row[0])

    def decision_by_key(self, idem_key: str) -> tuple[str | None, dict[str, Any]] | None:
        """(request hash, body) of the decision made for an idempotency key, or None."""
        row = self.read.execute("SELECT request_hash, body FROM decisions WHERE idem_key=?", (idem_key,)).fetchone()
        return None if row is None else (row[0], json.loads(row[1]))

    def decisions_since(self, since: int, limit: int) -> list[dict[str, Any]]:
        """Up to ``limit`` decisions with an id above ``since``, oldest first."""
        rows = self.read.execute("SELECT body FROM decisions WHERE id > ? ORDER BY id LIMIT ?", (since, limit))
        return [json.loads(body) for (body,) in rows]

    def counts(self) -> dict[str, int]:
        """Rows per log."""
        return {t: int(self.read.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0]) for t in _TABLES}


class _Transaction:
    def __init__(self, db: sqlite3.Connection) -> None:
        self.db = db

    def __enter__(self) -> None:
        self.db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.db.execute("COMMIT" if exc_type is None else "ROLLBACK")
