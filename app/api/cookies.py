"""The pages' tokens as httpOnly cookies, with CSRF protection (docs/server.md, "Tokens in
the browser").

A page never holds a token: joining (`cookie: true`) or `POST /api/login` sets it as a
cookie that scripts cannot read (`HttpOnly`), that no other site's request carries
(`SameSite=Strict`) and that only `/api` receives. One cookie per role: `handover_admin`,
and `handover_rater_<session id>` for each session this browser rates in, so a browser may
be the admin and a rater of several sessions at once.

Cookies are used only when a request names whose cookie to use in the header
`X-Handover-Caller: admin` or `X-Handover-Caller: rater:<session id>`. That header is the
CSRF guard: an HTML form cannot send it, and another origin's script cannot send it
without a CORS preflight, which this server never grants. An unsafe method (POST, PUT,
PATCH, DELETE) with a cookie is also refused unless `Sec-Fetch-Site` (when the browser
sends it) says same-origin and `Origin` (when sent) is this server's. An `Authorization`
header always wins: API clients and Swagger's "Authorize" never touch the cookies.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from urllib.parse import urlsplit

from fastapi import HTTPException, Request, Response

CALLER_HEADER = "X-Handover-Caller"
ADMIN_COOKIE = "handover_admin"
RATER_COOKIE_PREFIX = "handover_rater_"
COOKIE_PATH = "/api"  # the pages and the viewer never receive them
# A rater keeps one identity for the span of a study (agreement and reliability figures
# follow raters across visits); the admin types the token again after a working day.
RATER_COOKIE_MAX_AGE_S = 90 * 24 * 3600
ADMIN_COOKIE_MAX_AGE_S = 12 * 3600
UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_MAX_ID = 2**63 - 1
CALLER_PATTERN = re.compile(r"admin|rater:([1-9][0-9]{0,18})")


@dataclass(frozen=True)
class CookieCaller:
    """Whose cookie a request names: the admin (session_id None) or a session's rater."""

    session_id: int | None

    @property
    def cookie_name(self) -> str:
        if self.session_id is None:
            return ADMIN_COOKIE
        return f"{RATER_COOKIE_PREFIX}{self.session_id}"

    @property
    def header_value(self) -> str:
        return "admin" if self.session_id is None else f"rater:{self.session_id}"


def parse_caller(value: str) -> CookieCaller | None:
    """`admin` or `rater:<session id>` as a caller, None for anything else."""
    match = CALLER_PATTERN.fullmatch(value.strip())
    if match is None or (match.group(1) is not None and int(match.group(1)) > _MAX_ID):
        return None
    return CookieCaller(None if match.group(1) is None else int(match.group(1)))


def named_caller(request: Request) -> CookieCaller | None:
    """The caller the `X-Handover-Caller` header names, None without the header; 401 for a
    value that is neither `admin` nor `rater:<session id>`."""
    value = request.headers.get(CALLER_HEADER)
    if value is None:
        return None
    caller = parse_caller(value)
    if caller is None:
        raise HTTPException(
            401, f"{CALLER_HEADER} must be 'admin' or 'rater:<session id>', not {value[:40]!r}"
        )
    return caller


def cookie_token(request: Request) -> tuple[CookieCaller, str] | None:
    """The caller the request names and its cookie's token (after the same-origin check for
    unsafe methods), None if the request names none. 401 if the named cookie is missing."""
    caller = named_caller(request)
    if caller is None:
        return None
    check_same_origin(request)
    token = request.cookies.get(caller.cookie_name)
    if not token:
        whom = (
            "the admin" if caller.session_id is None else f"a rater of session {caller.session_id}"
        )
        raise HTTPException(401, f"this browser holds no cookie for {whom}: log in or join again")
    return caller, token


def check_cookie_holder(named: CookieCaller, *, admin: bool, session_id: int | None) -> None:
    """401 unless the cookie's token belongs to whom its name says (`admin`, or a rater of
    `session_id`): a cookie copied under another name answers nothing."""
    if (named.session_id is None) != admin or (not admin and named.session_id != session_id):
        raise HTTPException(401, f"the {named.cookie_name} cookie holds another caller's token")


def check_same_origin(request: Request) -> None:
    """403 for an unsafe method that another site started (CSRF), judged by the browser's
    `Sec-Fetch-Site` and by `Origin` against the request's `Host`."""
    if request.method not in UNSAFE_METHODS:
        return
    site = request.headers.get("sec-fetch-site")
    if site is not None and site not in ("same-origin", "none"):
        raise HTTPException(403, f"a cookie-authenticated {request.method} from a {site} page")
    origin = request.headers.get("origin")
    if origin is not None and urlsplit(origin).netloc != request.headers.get("host"):
        raise HTTPException(403, f"a cookie-authenticated {request.method} from another origin")


def set_token_cookie(
    response: Response, request: Request, caller: CookieCaller, token: str
) -> None:
    """Set `caller`'s cookie to `token` (Secure when the request came over https)."""
    response.set_cookie(
        caller.cookie_name,
        token,
        max_age=ADMIN_COOKIE_MAX_AGE_S if caller.session_id is None else RATER_COOKIE_MAX_AGE_S,
        path=COOKIE_PATH,
        secure=request.url.scheme == "https",
        httponly=True,
        samesite="strict",
    )


def clear_token_cookie(response: Response, request: Request, caller: CookieCaller) -> None:
    response.delete_cookie(
        caller.cookie_name,
        path=COOKIE_PATH,
        secure=request.url.scheme == "https",
        httponly=True,
        samesite="strict",
    )
