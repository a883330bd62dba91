"""Text from users (mine and site names, paths, policy names) made safe to print on a terminal."""

from __future__ import annotations

import unicodedata

from rich.markup import escape

_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t", "\x1b": "\\x1b"}
# line and paragraph separators and the bidirectional overrides change what a terminal shows around them
_FORMAT = {"\u2028", "\u2029", *map(chr, range(0x202A, 0x202F)), *map(chr, range(0x2066, 0x206A))}


def printable(text: object) -> str:
    """The text with control characters written as visible escapes, so it prints on one line as it is.

    Newlines, carriage returns, tabs, ESC (the start of an ANSI escape sequence), every other C0/C1 control
    character and the Unicode line separators and bidirectional overrides become ``\\n``, ``\\x1b``, ``\\u2028``,
    ... A backslash itself is kept, so ``printable`` is for display only, not a reversible encoding.

    Args:
        text: anything; it is converted with ``str`` first.

    Returns:
        The text with every control character replaced by its escape.
    """
    out = []
    for char in str(text):
        if char in _NAMED:
            out.append(_NAMED[char])
        elif char in _FORMAT or unicodedata.category(char) == "Cc":
            code = ord(char)
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}")
        else:
            out.append(char)
    return "".join(out)


def safe(text: object) -> str:
    """User text for a rich console string, table title or cell: control characters escaped, markup escaped.

    ``[/bold]`` in a mine name prints as ``[/bold]`` rather than closing a style (or raising
    ``rich.errors.MarkupError``), and a newline or an ANSI escape prints as ``\\n`` / ``\\x1b``.

    Args:
        text: anything; it is converted with ``str`` first.

    Returns:
        The text, safe to embed in rich markup.
    """
    return escape(printable(text))
