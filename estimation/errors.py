"""Exceptions raised by the numerical core.

Every error a user can cause by handing Talus bad input derives from a builtin,
so callers can catch it broadly, and names the field and the value::

    ValueError
     +-- TalusInputError          bad input, with the offending field named
          +-- ProfileError        a profile JSON that is missing a field or is non-physical
          +-- RecordingError      a recording CSV that cannot be read (row and column named)
          +-- ParameterError      an unknown estimator or a bad ``--param name=value``
          +-- IdentificationError a recording that cannot support a fit
"""

from __future__ import annotations


class TalusInputError(ValueError):
    """Bad input; the message names the field (and row, where there is one)."""


class ProfileError(TalusInputError):
    """A profile is missing a required field or holds a non-physical value."""


class RecordingError(TalusInputError):
    """A recording CSV cannot be used; ``row`` (1-based, header is row 1) and ``column``."""

    def __init__(self, message: str, *, row: int | None = None, column: str | None = None):
        where = []
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column {column!r}")
        prefix = (", ".join(where) + ": ") if where else ""
        super().__init__(prefix + message)
        self.row = row
        self.column = column


class ParameterError(TalusInputError):
    """An unknown estimator name, or a parameter override that is unknown or out of range."""


class IdentificationError(TalusInputError):
    """A recording that cannot support an identification (too short, no excitation, ...)."""
