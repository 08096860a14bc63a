"""Errors a command reports as one line with exit code 2."""


class UsageError(ValueError):
    """Bad command-line input (unknown option value, unusable output directory...)."""
