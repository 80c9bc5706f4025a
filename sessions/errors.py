"""Exceptions raised by the sessions store.

::

    Exception
     +-- StoreError                 anything the store refuses or cannot do
          +-- NotFound (LookupError)  no such subject / session / profile / user
          +-- Conflict              a second live session on a robot, a duplicate code, ...
          +-- StoreInputError (TalusInputError)  a bad value, with the field named
          +-- LimitReached          too many unfinished jobs (per user or in total)
          +-- DataDirError (TalusInputError)  a data folder this process cannot write in

``StoreInputError`` also derives from :class:`estimation.errors.TalusInputError`
(a ``ValueError``) so the CLI reports it like any other bad input.
"""

from __future__ import annotations

from estimation.errors import TalusInputError


class StoreError(Exception):
    """The store refused or could not carry out an operation."""


class NotFound(StoreError, LookupError):
    """The named record does not exist."""


class Conflict(StoreError):
    """The operation conflicts with the stored state (e.g. a robot already has a live session)."""


class StoreInputError(StoreError, TalusInputError):
    """A value handed to the store is invalid; ``field`` names it."""

    def __init__(self, message: str, *, field: str | None = None):
        super().__init__(message)
        self.field = field


class LimitReached(StoreError):
    """A per-user or total limit is reached (the API answers 429 with ``Retry-After``)."""

    def __init__(self, message: str, *, retry_after_s: float = 5.0):
        super().__init__(message)
        self.retry_after_s = retry_after_s


class DataDirError(StoreError, TalusInputError):
    """The data folder cannot be written by this process (the message says whose it is and
    how to fix it). A :class:`~estimation.errors.TalusInputError` too, so every command
    reports it in one line and exits non-zero, without a traceback."""
