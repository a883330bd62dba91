"""Bearer tokens with scopes, held as hashes and compared in constant time; session cookies for the map."""

from __future__ import annotations

import hashlib
import hmac
import secrets
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from pitfleet.errors import ConfigError

SCOPES = ("read", "dispatch", "admin")
MAX_TOKENS = 1000
"""token entries in ``--tokens`` / ``PITFLEET_TOKENS``"""
MIN_TOKEN_CHARS = 16
"""shortest token accepted (a guessable token is no protection)"""
MAX_TOKEN_CHARS = 256
SESSION_COOKIE = "pitfleet_session"
SESSION_TTL_S = 8 * 3600.0
"""lifetime of a map session (one shift)"""
MAX_SESSIONS = 256
"""live sessions kept (the oldest goes first)"""


@dataclass(frozen=True)
class Principal:
    """Who is calling and what they may do."""

    name: str
    scopes: frozenset[str]


def _digest(token: str) -> bytes:
    return hashlib.sha256(token.encode("utf-8", "surrogateescape")).digest()


class TokenTable:
    """The configured tokens (hashes only).

    Args:
        entries: ``(name, token, scopes)`` triples.
    """

    def __init__(self, entries: list[tuple[str, str, frozenset[str]]]) -> None:
        self._entries = [(_digest(token), Principal(name, scopes)) for name, token, scopes in entries]

    def __len__(self) -> int:
        return len(self._entries)

    def check(self, token: str) -> Principal | None:
        """The principal of a token, or None; every entry is compared (constant time in the token)."""
        if len(token) > MAX_TOKEN_CHARS:
            return None
        digest = _digest(token)
        found = None
        for known, principal in self._entries:
            if hmac.compare_digest(known, digest):
                found = principal
        return found


def parse_tokens(text: str, separator: str, source: str) -> list[tuple[str, str, frozenset[str]]]:
    """Token entries ``name:token:scope,scope`` separated by ``separator`` (blank entries and ``#`` lines skipped).

    Raises:
        ConfigError: a malformed entry (named by its number, never echoing the token).
    """
    out: list[tuple[str, str, frozenset[str]]] = []
    names = set()
    tokens: dict[str, int] = {}
    for number, raw in enumerate(text.split(separator), 1):
        entry = raw.strip()
        if not entry or entry.startswith("#"):
            continue
        parts = entry.split(":")
        if len(parts) != 3 or not parts[0] or not parts[1]:
            raise ConfigError(f"{source}: entry {number} is not name:token:scope,scope; write one entry as "
                              "fms:<token>:read,dispatch")
        name, token, scopes_text = parts
        if token != token.strip() or any(c.isspace() for c in token):
            raise ConfigError(f"{source}: entry {number} ({name}) has whitespace in its token; use a token without "
                              "spaces (e.g. python -c 'import secrets; print(secrets.token_urlsafe(32))')")
        if not MIN_TOKEN_CHARS <= len(token) <= MAX_TOKEN_CHARS:
            raise ConfigError(f"{source}: entry {number} ({name}) has a token of {len(token)} characters; use "
                              f"{MIN_TOKEN_CHARS} to {MAX_TOKEN_CHARS} (e.g. python -c 'import secrets; "
                              "print(secrets.token_urlsafe(32))')")
        scopes = frozenset(s.strip() for s in scopes_text.split(",") if s.strip())
        unknown = sorted(scopes - set(SCOPES))
        if not scopes or unknown:
            raise ConfigError(f"{source}: entry {number} ({name}) has scopes {sorted(scopes) or 'none'}; choose "
                              f"from {', '.join(SCOPES)}")
        if name in names:
            raise ConfigError(f"{source}: entry {number} repeats the name {name!r}; give each token its own name")
        names.add(name)
        if token in tokens:
            raise ConfigError(f"{source}: entry {number} repeats the token of entry {tokens[token]}; give each name "
                              "its own token")
        tokens[token] = number
        out.append((name, token, scopes))
        if len(out) > MAX_TOKENS:
            raise ConfigError(f"{source}: more than {MAX_TOKENS} tokens; keep at most {MAX_TOKENS}")
    return out


def load_tokens(path: str | None, env_value: str | None) -> TokenTable:
    """The tokens of ``--tokens FILE`` (one entry a line) and ``PITFLEET_TOKENS`` (entries separated by ``;``)."""
    entries = []
    if path:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            reason = err.strerror if isinstance(err, OSError) and err.strerror else type(err).__name__
            raise ConfigError(f"--tokens: {path} cannot be read ({reason}); check the path, or give a readable "
                              "UTF-8 file of name:token:scope,scope lines") from None
        entries += parse_tokens(text, "\n", "--tokens")
    if env_value:
        entries += parse_tokens(env_value, ";", "PITFLEET_TOKENS")
    names = [name for name, _, _ in entries]
    if len(names) != len(set(names)):
        raise ConfigError("--tokens: a name is in both --tokens and PITFLEET_TOKENS; give each token its own name")
    if len({token for _, token, _ in entries}) != len(entries):  # one token, two names: never the wider scope
        raise ConfigError("--tokens: a token is in both --tokens and PITFLEET_TOKENS; give each name its own token")
    return TokenTable(entries)


class Sessions:
    """Map sessions: a random id (kept as a hash) standing for a read token, for EventSource, which cannot send
    a bearer header."""

    def __init__(self) -> None:
        self._live: OrderedDict[bytes, tuple[float, Principal]] = OrderedDict()

    def open(self, principal: Principal) -> str:
        """A new session id for ``principal``."""
        session = secrets.token_urlsafe(32)
        self._live[_digest(session)] = (time.monotonic() + SESSION_TTL_S, principal)
        while len(self._live) > MAX_SESSIONS:
            self._live.popitem(last=False)
        return session

    def check(self, session: str) -> Principal | None:
        """The principal of a live session, or None."""
        if len(session) > MAX_TOKEN_CHARS:
            return None
        entry = self._live.get(_digest(session))
        if entry is None:
            return None
        if entry[0] < time.monotonic():
            self._live.pop(_digest(session), None)
            return None
        return entry[1]
