"""Exceptions that the CLI turns into a one-line message and a non-zero exit."""

from __future__ import annotations

from pathlib import Path


class HeadfitError(Exception):
    """A problem with the user's input or configuration, explained in one line.

    The message names the input (file, sample, key) and what is wrong with it.
    """


class InputError(HeadfitError):
    """An input file or folder is missing, unreadable or unusable."""

    def __init__(self, path: Path | str, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")

    def __reduce__(self):
        # raised in a worker process, it must cross back to the parent intact
        return (type(self), (self.path, self.problem))


class ConfigError(HeadfitError):
    """A configuration value or sample-sheet row is invalid."""
