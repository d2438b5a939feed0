"""User-facing errors.

A :class:`VvnError` (a :class:`ValueError`) is a mistake in what the user gave (a missing or corrupt file, an unknown class,
a bad setting). The CLI prints its message on one line and exits with code 2; it never shows a
traceback for one.
"""

from __future__ import annotations

__all__ = ["VvnError"]


class VvnError(ValueError):
    """A user error: the message names the file, instance or setting at fault."""
