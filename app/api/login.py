"""The pages' log-in and log-out: a token becomes (or stops being) the browser's httpOnly
cookie (app/api/cookies.py). API clients never need these: they send the bearer token."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response

from app.api import cookies, schemas
from app.api.deps import caller_for_token
from app.api.responses import BODY, errors

router = APIRouter(prefix="/api", tags=["login"])


@router.post(
    "/login",
    response_model=schemas.LoginOut,
    responses=errors(
        401,
        403,
        *BODY,
        why={401: "an unknown token", 403: "a log-in from another site's page"},
    ),
)
async def login(body: schemas.LoginIn, request: Request, response: Response) -> schemas.LoginOut:
    """Keep an admin or rater token as this browser's httpOnly cookie (the admin's, or the
    cookie of the rater's session); pages then name it in `X-Handover-Caller`."""
    cookies.check_same_origin(request)
    caller = await caller_for_token(request, body.token)
    rater = caller.rater
    named = cookies.CookieCaller(None if rater is None else rater.session_id)
    cookies.set_token_cookie(response, request, named, body.token)
    if rater is None:
        return schemas.LoginOut(caller="admin", rater=None)
    me = schemas.Me(id=rater.id, name=rater.name, session_id=rater.session_id)
    return schemas.LoginOut(caller="rater", rater=me)


@router.post(
    "/logout",
    status_code=204,
    response_class=Response,
    responses=errors(403, *BODY, why={403: "a log-out from another site's page"}),
)
def logout(body: schemas.LogoutIn, request: Request) -> Response:
    """Clear one of this browser's cookies (`admin` or `rater:<session id>`); the token itself
    stays valid (a rater who logs in with it again is the same rater)."""
    cookies.check_same_origin(request)
    named = cookies.parse_caller(body.caller)
    if named is None:  # LogoutIn refuses what parse_caller does not read
        raise HTTPException(422, f"caller: {body.caller!r} names no cookie")
    response = Response(status_code=204)
    cookies.clear_token_cookie(response, request, named)
    return response
