"""The project's exceptions. Expected failures (an unreachable target) are values, not exceptions."""

from __future__ import annotations


class PliantError(Exception):
    """Base class of every pliant error."""


class InvalidInputError(PliantError, ValueError):
    """A public function received an array of the wrong shape, a non-finite value or a bad option."""


class ParamsError(PliantError, ValueError):
    """A parameter file is missing a key, has a non-finite or an out-of-range value. ``errors``
    lists every problem found (the message joins them)."""

    def __init__(self, message: str, errors: list[str] | None = None) -> None:
        super().__init__(message)
        self.errors = errors or [message]


class OutOfRangeError(PliantError, ValueError):
    """A query lies outside the range a model was characterised over (e.g. a stiffness)."""
