"""The error answers each route declares in the OpenAPI schema, from one table.

A route lists the statuses it can answer (`errors(*ADMIN, *BY_ID)`), so the schema at
`/docs` and docs/openapi.json says what a client must handle: every 422 has the body
`ValidationErrorOut` (app/api/errors.py makes it so), every other error `ErrorOut`. FastAPI
adds its own 422 (`HTTPValidationError`, a list that this app never answers) to every
route with parameters that declares none, so every such route lists 422 here; the OpenAPI
test checks that none is left.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel

from app.api.schemas import ErrorOut, ValidationErrorOut

Responses = dict[int | str, dict[str, Any]]

_RETRY_AFTER = {
    "Retry-After": {
        "description": "seconds to wait before asking again",
        "schema": {"type": "integer"},
    }
}
_ERRORS: dict[int, tuple[type[BaseModel], str]] = {
    401: (
        ErrorOut,
        "no token, an Authorization header that is not 'Bearer <token>', or an unknown token",
    ),
    403: (
        ErrorOut,
        "the token's caller may not do this: a rater on an admin route, the "
        "admin on a rater's route, or a rater of another session",
    ),
    404: (ErrorOut, "an id that names no row"),
    409: (ErrorOut, "refused in the current state"),
    413: (ErrorOut, "a request body larger than the server's MAX_BODY_BYTES"),
    422: (ValidationErrorOut, "a refused field, or a body that is not JSON"),
    429: (ErrorOut, "too many attempts: try again after Retry-After seconds"),
    503: (ErrorOut, "a trial's files cannot be read now (Retry-After: they are being made again)"),
}
_HEADERS: dict[int, dict[str, Any]] = {429: _RETRY_AFTER, 503: _RETRY_AFTER}

# The statuses of a kind of route, to spread into `errors(...)`.
TOKEN = (401,)  # needs a token (any caller)
ROLE = (401, 403)  # needs a token of one role (admin or rater), or of the session's callers
BY_ID = (404, 422)  # ids in the path: not an id in range (422), no such row (404)
BODY = (413, 422)  # reads a JSON body

# An operation whose token is optional: the bearer token, or no security at all.
OPTIONAL_TOKEN: dict[str, Any] = {"security": [{}]}


def errors(*statuses: int, why: Mapping[int, str] | None = None) -> Responses:
    """`responses=` for a route answering these statuses; `why` says, per status, what it
    means on this route (instead of the table's general sentence)."""
    why = why or {}
    out: Responses = {}
    for status in sorted(set(statuses)):
        model, description = _ERRORS[status]
        out[status] = {"model": model, "description": why.get(status, description)}
        if status in _HEADERS:
            out[status]["headers"] = _HEADERS[status]
    return out


# The schema of a file's bytes (a replay, a zip).
BINARY: dict[str, Any] = {"type": "string", "format": "binary"}


def binary(media_type: str, description: str) -> Responses:
    """The 200 of a route answering a file of `media_type` instead of JSON."""
    return {200: {"description": description, "content": {media_type: {"schema": BINARY}}}}
