"""Error types shared by every layer (so that no layer imports one above it to raise them)."""

from __future__ import annotations


class UsageError(Exception):
    """A user error (bad option, file or value): ``hsv`` prints it as one line and exits with status 2."""
