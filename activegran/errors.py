"""One-line error text, shared by the command line, the config and the sweep.

Every user error of activegran ends in one line: these helpers make a
message, a quoted value or an exception fit on one.  No Taichi here.
"""

from __future__ import annotations

import math


def one_line(exc: BaseException | str, last: bool = False) -> str:
    """An exception (type-prefixed) or a text as one line: its first (or last) non-empty line."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    line = (lines[-1] if last else lines[0]) if lines else ""
    if isinstance(exc, BaseException):
        return f"{type(exc).__name__}: {line}" if line else type(exc).__name__
    return line


def one_line_text(text: str) -> str:
    """``text`` on one line: control characters (a newline in a key, ...) escaped as in repr."""
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in str(text))


def joined(text) -> str:
    """``text`` (or an exception's message) on one line: every run of white space, newlines
    included, as one space."""
    return " ".join(str(text).split())


def show(value, limit: int = 80) -> str:
    """A value for a message: its repr, cut to ``limit`` characters (huge ints by digit count)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        if value.bit_length() < 1000:
            return f"{value:.3g}"
        return f"an integer of {int(value.bit_length() * math.log10(2)) + 1} digits"
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


__all__ = ["joined", "one_line", "one_line_text", "show"]


class SimulationError(RuntimeError):
    """The dynamics went wrong (one-line message naming step, system and cause)."""


class Interrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM stopped a run after a checkpoint (``str``: what to do next)."""

    def __init__(self, message: str, signum: int = 2):   # SIGINT
        super().__init__(message)
        self.signum = signum
