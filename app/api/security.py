"""Security headers on every response: what the browser may load, frame and send on.

- `Content-Security-Policy`: our pages (`/ui`, the API) load scripts only from this server
  (`script-src 'self'`, no inline script). Two areas need more, and get it alone:
  - viser's client (`/viewer/`) is one page whose inline script unpacks its bundle with
    WebAssembly, runs it as an inline module and evaluates strings as code, so it needs
    `'unsafe-inline'`, `'unsafe-eval'` and `'wasm-unsafe-eval'` for scripts, and it
    fetches its decoders and its environment map from `data:` URLs. It only ever loads
    replays this server wrote, and it is framed by our own pages only.
  - Swagger UI (`/docs`) loads everything from this server: FastAPI's page, and swagger-ui's
    own files (vendored from `swagger-ui-dist`, Apache-2.0) under `/docs/assets/`. That
    page starts Swagger UI with one inline script, and its OAuth2 redirect page is one
    inline script: each of the two pages allows exactly its own inline scripts, by their
    SHA-256 hashes (`csp_api_docs`), and no other. Its images are this server's and the
    `data:` icons of its CSS, its styles this server's alone. ReDoc (`/redoc`) is off.
  Inline styles stay allowed everywhere else (the chart library and the pages set some).
- `X-Content-Type-Options: nosniff`: a replay or an export is never run as a script.
- `X-Frame-Options` and `frame-ancestors`: only this server's pages frame its pages.
- `Referrer-Policy: no-referrer`: a join link's code never leaves in a Referer header.
"""

from __future__ import annotations

import base64
import hashlib
import re
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

_BASE = {
    "default-src": "'self'",
    "img-src": "'self' data: blob:",
    "font-src": "'self' data:",
    "connect-src": "'self'",
    "worker-src": "'self' blob:",
    "frame-src": "'self'",
    "frame-ancestors": "'self'",
    "object-src": "'none'",
    "base-uri": "'self'",
    "form-action": "'self'",
    "script-src": "'self'",
    "style-src": "'self' 'unsafe-inline'",
}


def _policy(**changes: str) -> str:
    """The base policy with some directives replaced (a browser takes only the first of
    a repeated directive, so each appears once)."""
    directives = {**_BASE, **{k.replace("_", "-"): v for k, v in changes.items()}}
    return "; ".join(f"{k} {v}" for k, v in directives.items())


CSP_PAGES = _policy()
CSP_VIEWER = _policy(
    script_src="'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval'",
    connect_src="'self' data: blob:",
)
# Swagger UI: its CSS draws its icons from data: URLs; it sets no inline style markup
_API_DOCS = {"img_src": "'self' data:", "style_src": "'self'"}
CSP_API_DOCS = _policy(**_API_DOCS)  # its assets (and any other /docs path): no inline script
_INLINE_SCRIPT = re.compile(r"<script>(.*?)</script>", re.DOTALL)


def csp_api_docs(page: str) -> str:
    """The policy of one of Swagger UI's HTML pages: CSP_API_DOCS, and that page's own
    inline scripts (each `<script>` without attributes) allowed by their SHA-256 hashes."""
    hashes = [
        "'sha256-" + base64.b64encode(hashlib.sha256(body.encode()).digest()).decode() + "'"
        for body in _INLINE_SCRIPT.findall(page)
    ]
    return _policy(**_API_DOCS, script_src=" ".join(["'self'", *hashes]))


COMMON = {
    "x-content-type-options": "nosniff",
    "x-frame-options": "SAMEORIGIN",
    "referrer-policy": "no-referrer",
}

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]


def csp_for(path: str) -> str:
    """The Content-Security-Policy of the response to a request for `path`."""
    if path.startswith("/viewer"):
        return CSP_VIEWER
    if path == "/docs" or path.startswith("/docs/"):
        return CSP_API_DOCS
    return CSP_PAGES


class SecurityHeaders:
    """ASGI middleware: adds the headers above to every HTTP response (errors included),
    keeping any the route set itself."""

    def __init__(self, app: Callable[..., Awaitable[None]]) -> None:
        self.app = app

    async def __call__(
        self,
        scope: Scope,
        receive: Callable[[], Awaitable[Message]],
        send: Callable[[Message], Awaitable[None]],
    ) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        wanted = {**COMMON, "content-security-policy": csp_for(scope.get("path", ""))}

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {k.decode("latin-1").lower() for k, _ in headers}
                headers += [(k.encode(), v.encode()) for k, v in wanted.items() if k not in present]
                message["headers"] = headers
            await send(message)

        await self.app(scope, receive, with_headers)
