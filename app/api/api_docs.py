"""The API documentation at /docs: FastAPI's Swagger UI page, with swagger-ui's files served
from this server (frontend/vendor/swagger-ui, the npm package swagger-ui-dist 5.31.0,
Apache-2.0) instead of a CDN, its license and notice at /docs/LICENSE, and FastAPI's
OAuth2 redirect page. Each page's Content-Security-Policy allows only its own inline
script, by hash (app.api.security.csp_api_docs). ReDoc is off: no package ships its
standalone script with its license outside another framework. None of these routes is in
the OpenAPI schema.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse, PlainTextResponse
from fastapi.staticfiles import StaticFiles

from app.api.security import csp_api_docs

ASSETS_URL = "/docs/assets"
REDIRECT_URL = "/docs/oauth2-redirect"


def install(app: FastAPI, swagger_ui_dir: Path) -> None:
    """Mount swagger-ui's files from `swagger_ui_dir` and add /docs, its redirect page and
    /docs/LICENSE (swagger-ui's LICENSE followed by its NOTICE)."""
    app.mount(ASSETS_URL, StaticFiles(directory=swagger_ui_dir), name="api-docs-assets")
    pages = {
        "docs": get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{app.title} - Swagger UI",
            oauth2_redirect_url=REDIRECT_URL,
            swagger_js_url=f"{ASSETS_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{ASSETS_URL}/swagger-ui.css",
            swagger_favicon_url=f"{ASSETS_URL}/favicon-32x32.png",
        ),
        "redirect": get_swagger_ui_oauth2_redirect_html(),
    }
    html = {name: bytes(response.body).decode() for name, response in pages.items()}
    policy = {name: csp_api_docs(text) for name, text in html.items()}
    license_text = "\n".join(
        (swagger_ui_dir / name).read_text(encoding="utf-8") for name in ("LICENSE", "NOTICE")
    )

    def page(name: str) -> HTMLResponse:
        return HTMLResponse(html[name], headers={"content-security-policy": policy[name]})

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return page("docs")

    @app.get(REDIRECT_URL, include_in_schema=False)
    def swagger_ui_redirect() -> HTMLResponse:
        return page("redirect")

    @app.get("/docs/LICENSE", include_in_schema=False)
    def swagger_ui_license() -> PlainTextResponse:
        return PlainTextResponse(license_text)
