"""Security headers on every response: what the browser may load, frame and send on.

- `Content-Security-Policy`: our pages (`/ui`, the API) load scripts only from this server
  (`script-src 'self'`, no inline script). Two areas need more, and get it alone:
  - viser's client (`/viewer/`) is one page whose inline script unpacks its bundle with
    WebAssembly, runs it as an inline module and evaluates strings as code, so it needs
    `'unsafe-inline'`, `'unsafe-eval'` and `'wasm-unsafe-eval'` for scripts, and it
    fetches its decoders and its environment map from `data:` URLs. It only ever loads
    replays this server wrote, and it is framed by our own pages only.
  - FastAPI's Swagger UI and ReDoc (`/docs`, `/redoc`) load their assets from their CDN
    with an inline starter script.
  Inline styles stay allowed everywhere (the chart library and the pages set some).
- `X-Content-Type-Options: nosniff`: a replay or an export is never run as a script.
- `X-Frame-Options` and `frame-ancestors`: only this server's pages frame its pages.
- `Referrer-Policy: no-referrer`: a join link's code never leaves in a Referer header.
"""

from __future__ import annotations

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
API_DOCS_CDN = "https://cdn.jsdelivr.net"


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
CSP_API_DOCS = _policy(
    script_src=f"'self' 'unsafe-inline' {API_DOCS_CDN}",
    style_src=f"'self' 'unsafe-inline' {API_DOCS_CDN}",
    img_src="'self' data: https://fastapi.tiangolo.com",
)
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
    if path in ("/docs", "/redoc") or path.startswith("/docs/"):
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
