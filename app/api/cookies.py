"""The pages' tokens as httpOnly cookies, with CSRF protection (docs/server.md, "Tokens in
the browser").

A page never holds a token: joining (`cookie: true`) or `POST /api/login` sets it as a
cookie that scripts cannot read (`HttpOnly`) and that no other site's request carries
(`SameSite=Strict`). One cookie per role: `handover_admin`, and `handover_rater_<session
id>` for each session this browser rates in, so a browser may be the admin and a rater of
several sessions at once. Over https (the request's scheme, or an https `PUBLIC_URL` behind
a proxy) the names carry the `__Host-` prefix: `Secure`, `Path=/`, no `Domain`, so a page of
a sibling subdomain cannot plant its own rater's token in them; over plain http (loopback)
they have no prefix and `Path=/api`. A rater's cookie is set again whenever the station
asks `GET /api/me`, so it lasts 90 days from the rater's last visit.

Cookies are used only when a request names whose cookie to use in the header
`X-Handover-Caller: admin` or `X-Handover-Caller: rater:<session id>`. That header is the
CSRF guard: an HTML form cannot send it, and another origin's script cannot send it
without a CORS preflight, which this server never grants. An unsafe method (POST, PUT,
PATCH, DELETE) with a cookie is also refused when the browser's `Sec-Fetch-Site` says
another site started it, or, from a browser that does not send that header, when `Origin`
names neither the request's `Host` nor `PUBLIC_URL` (hosts compared without case and
without default ports). An `Authorization` header always wins: API clients and Swagger's
"Authorize" never touch the cookies.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from urllib.parse import urlsplit

from fastapi import HTTPException, Request, Response

CALLER_HEADER = "X-Handover-Caller"
ADMIN_COOKIE = "handover_admin"
RATER_COOKIE_PREFIX = "handover_rater_"
HOST_PREFIX = "__Host-"  # over https (RFC 6265bis, "cookie name prefixes")
PLAIN_PATH = "/api"  # over plain http the pages and the viewer never receive them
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

    def cookie_name(self, secure: bool) -> str:
        """The cookie's name (`__Host-` prefixed when `secure`)."""
        base = (
            ADMIN_COOKIE if self.session_id is None else f"{RATER_COOKIE_PREFIX}{self.session_id}"
        )
        return f"{HOST_PREFIX}{base}" if secure else base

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
    token = request.cookies.get(caller.cookie_name(is_secure(request)))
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
        raise HTTPException(401, f"the {named.header_value} cookie holds another caller's token")


def check_same_origin(request: Request) -> None:
    """403 for an unsafe method that another site started (CSRF): by the browser's
    `Sec-Fetch-Site` when it sends one, else by `Origin` (when sent) against the request's
    `Host` and `PUBLIC_URL`."""
    if request.method not in UNSAFE_METHODS:
        return
    site = request.headers.get("sec-fetch-site")
    if site is not None:
        if site not in ("same-origin", "none"):
            raise HTTPException(403, f"a cookie-authenticated {request.method} from a {site} page")
        return
    origin = request.headers.get("origin")
    if origin is None:
        return
    ours = {_host_port(request.url.scheme, request.headers.get("host", ""))}
    public_url = request.app.state.settings.public_url
    if public_url:
        parts = urlsplit(public_url)
        ours.add(_host_port(parts.scheme, parts.netloc))
    parts = urlsplit(origin)
    if _host_port(parts.scheme, parts.netloc) not in ours:
        raise HTTPException(403, f"a cookie-authenticated {request.method} from another origin")


_DEFAULT_PORTS = {"http": "80", "https": "443"}


def _host_port(scheme: str, netloc: str) -> str:
    """`host:port` in lower case with the scheme's default port dropped."""
    netloc = netloc.lower()
    default = _DEFAULT_PORTS.get(scheme.lower())
    if default is not None and netloc.endswith(f":{default}"):
        netloc = netloc[: -len(default) - 1]
    return netloc


def is_secure(request: Request) -> bool:
    """Whether the browser reached this server over https: the request's scheme, or an
    https `PUBLIC_URL` (a TLS proxy in front that uvicorn does not take forwarded headers
    from)."""
    public_url = request.app.state.settings.public_url
    return request.url.scheme == "https" or bool(public_url and public_url.startswith("https://"))


def set_token_cookie(
    response: Response, request: Request, caller: CookieCaller, token: str
) -> None:
    """Set `caller`'s cookie to `token`."""
    secure = is_secure(request)
    response.set_cookie(
        caller.cookie_name(secure),
        token,
        max_age=ADMIN_COOKIE_MAX_AGE_S if caller.session_id is None else RATER_COOKIE_MAX_AGE_S,
        path="/" if secure else PLAIN_PATH,
        secure=secure,
        httponly=True,
        samesite="strict",
    )


def clear_token_cookie(response: Response, request: Request, caller: CookieCaller) -> None:
    secure = is_secure(request)
    response.delete_cookie(
        caller.cookie_name(secure),
        path="/" if secure else PLAIN_PATH,
        secure=secure,
        httponly=True,
        samesite="strict",
    )


def renew_cookie(response: Response, request: Request) -> None:
    """Set the cookie the request named again, with a fresh max-age (a sliding expiry)."""
    named = named_caller(request)
    if named is None or request.headers.get("authorization"):
        return  # not a cookie's request: a bearer token wins
    token = request.cookies.get(named.cookie_name(is_secure(request)))
    if token:
        set_token_cookie(response, request, named, token)
