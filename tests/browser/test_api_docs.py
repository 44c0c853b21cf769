"""The API docs page renders Swagger UI in Chromium from this server's files alone, under its
Content-Security-Policy, with no violation."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any
from urllib.parse import urlsplit

from tests.browser.conftest import Live, shot

REPORT_VIOLATIONS = """document.addEventListener('securitypolicyviolation', e =>
    console.error(`CSP violation: ${e.violatedDirective} ${e.blockedURI}`))"""


def test_docs_renders_every_operation_from_this_server(
    live: Live, new_page: Callable[..., Any]
) -> None:
    page = new_page()
    errors: list[str] = []
    hosts: set[str] = set()
    page.add_init_script(REPORT_VIOLATIONS)
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("request", lambda r: hosts.add(urlsplit(r.url).netloc))
    page.goto(f"{live.url}/docs")
    page.wait_for_selector(".opblock")
    schema = live.http.get("/openapi.json").json()
    operations = sum(len(methods) for methods in schema["paths"].values())
    assert page.locator(".opblock").count() == operations
    # an operation opens, and "Authorize" shows the bearer scheme
    page.locator(".opblock-summary").first.click()
    page.wait_for_selector(".opblock .try-out__btn")
    page.locator("button.authorize").first.click()
    page.wait_for_selector(".auth-container")
    shot(page, "api-docs")
    assert hosts == {urlsplit(live.url).netloc}
    assert not errors, errors
