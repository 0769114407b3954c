"""Exceptions reported in one line: what the sweep, the plant check and the command lines
print for an error instead of a traceback."""

from __future__ import annotations


def first_line(e: BaseException) -> str:
    """The first line of ``e``'s message ('' for an empty one)."""
    lines = str(e).splitlines()
    return lines[0] if lines else ""


def said(e: BaseException) -> str:
    """``Type: first line of the message``."""
    return f"{type(e).__name__}: {first_line(e)}"
