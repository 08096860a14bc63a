"""The error of a file that is not a usable recording (importing it loads no MCAP code)."""

from __future__ import annotations


class RecordingError(ValueError):
    """A file that is not a usable recording; the message says what is wrong with it."""
