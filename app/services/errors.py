"""What a service refuses, by kind; the API maps each kind to an HTTP status (app/api/errors.py).

Services know no HTTP: they raise one of these with a message that names what is wrong.
Not a ValueError: an `except ValueError` around a parse or a numeric step must never swallow
a refusal that the API should answer with its own status.
"""

from __future__ import annotations


class DomainError(Exception):
    """A request the service refuses; `message` says why."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class NotFoundError(DomainError):
    """Something the request names does not exist."""


class InvalidError(DomainError):
    """A value is outside what the service accepts."""


class ConflictError(DomainError):
    """The request clashes with the stored state (a used client_id, a trial not done...)."""


class ForbiddenError(DomainError):
    """The caller may not act on this (another session's rater)."""
