"""The API's error answers: the status of each kind of service refusal
(app/services/errors.py), and 422 bodies that name the bad field.

Every 422 has the body `{"detail": "<field>: <message>; ...", "errors": [{"field",
"message"}]}` (`ValidationErrorOut` in app/api/schemas.py), whether pydantic refused a
field, the body could not be parsed at all (not JSON, not UTF-8, nested too deeply), or a
route or a service refused a value (its message, which names the field as
"<field>: ..." where it can); every other error is FastAPI's `{"detail": "..."}`. A
service's refusal (`DomainError`) that reaches FastAPI is answered with its kind's status
(`STATUS`): routes do not catch it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response

from app.services.errors import (
    ConflictError,
    DomainError,
    ForbiddenError,
    InvalidError,
    NotFoundError,
)

STATUS: dict[type[DomainError], int] = {
    NotFoundError: 404,
    InvalidError: 422,
    ConflictError: 409,
    ForbiddenError: 403,
}


def http_error(exc: DomainError) -> HTTPException:
    """The HTTPException for a service's refusal: its kind's status (the nearest kind it
    derives from; 400 for a plain DomainError) and its message."""
    status = next((STATUS[k] for k in type(exc).__mro__ if k in STATUS), 400)
    return HTTPException(status, exc.message)


def _field_of(error: dict[str, Any]) -> str:
    loc = [str(p) for p in error.get("loc", ()) if p not in ("body", "query", "path")]
    return ".".join(loc) or "body"


def _unprocessable(errors: list[dict[str, Any]]) -> JSONResponse:
    """422 whose detail is one readable sentence naming each bad field."""
    message = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
    return JSONResponse(
        status_code=422, content={"detail": message or "invalid request", "errors": errors}
    )


async def _validation_error(_: Request, exc: Exception) -> Response:
    assert isinstance(exc, RequestValidationError)
    return _unprocessable(
        [{"field": _field_of(e), "message": str(e.get("msg", "invalid"))} for e in exc.errors()]
    )


# "trial_b: trial 7 does not exist": the field a refusal's message names, and the rest.
_NAMED_FIELD = re.compile(r"([A-Za-z_][\w.]*): (.+)", re.DOTALL)


def _refused(detail: str, headers: Mapping[str, str] | None) -> JSONResponse:
    """A 422 raised as an HTTPException (a route's or a service's refusal), with the same
    body as pydantic's: its message as it is, and the field it names (`request` when it
    names none, e.g. "trial_a and trial_b must differ")."""
    named = _NAMED_FIELD.fullmatch(detail)
    field, message = (named.group(1), named.group(2)) if named else ("request", detail)
    return JSONResponse(
        status_code=422,
        headers=headers,
        content={"detail": detail, "errors": [{"field": field, "message": message}]},
    )


FASTAPI_PARSE_FAILURE = "There was an error parsing the body"


def _parse_failure(exc: BaseException | None) -> str | None:
    """Why FastAPI could not parse a body (its 400 carries the cause), or None."""
    if isinstance(exc, UnicodeDecodeError):
        return f"not valid UTF-8 (byte {exc.start})"
    if isinstance(exc, RecursionError):
        return "nested too deeply to parse"
    if exc is not None:
        return f"could not be parsed ({type(exc).__name__})"
    return None


async def _http_error(request: Request, exc: Exception) -> Response:
    """FastAPI's "400 There was an error parsing the body" becomes a 422 naming the body
    and the cause, a 422 raised by hand gets its `errors`; every other HTTPException is
    answered as FastAPI would."""
    from fastapi.exception_handlers import http_exception_handler

    assert isinstance(exc, StarletteHTTPException)
    reason = (
        _parse_failure(exc.__cause__)
        if exc.status_code == 400 and exc.detail == FASTAPI_PARSE_FAILURE
        else None
    )
    if reason is not None:
        return _unprocessable([{"field": "body", "message": reason}])
    if exc.status_code == 422 and isinstance(exc.detail, str):
        return _refused(exc.detail, exc.headers)
    return await http_exception_handler(request, exc)


async def _domain_error(request: Request, exc: Exception) -> Response:
    """A service's refusal that a route let through: answered as `http_error` says, so a
    route never catches DomainError just to translate it."""
    assert isinstance(exc, DomainError)
    return await _http_error(request, http_error(exc))


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(DomainError, _domain_error)
