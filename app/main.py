"""create_app(): the FastAPI application — routers, error format, body limits, static files,
viser's client, and the lifespan that migrates the database and runs the orchestrator."""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import secrets
import sys
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, HTTPException
from fastapi.responses import RedirectResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy import func, select

from app.api import (
    access_log,
    api_docs,
    dashboard,
    exports,
    feedback,
    learning,
    login,
    sessions,
    trials,
)
from app.api.errors import install_error_handlers
from app.api.join_limits import JoinLimiter
from app.api.security import SecurityHeaders
from app.api.timing import ServerTiming
from app.db import models
from app.db.engine import make_engine, make_sessionmaker, upgrade_to_head
from app.resources import resource_root
from app.services import server_lock, tokens
from app.services.errors import DomainError
from app.services.holds import HoldBook
from app.services.orchestrator import Orchestrator
from app.services.ray_pool import RayExecutor
from app.services.server_lock import ServerAlreadyRunningError, ServerLock
from app.services.session_config import SessionConfig
from app.services.sessions import create_session
from app.services.storage import Storage
from app.services.writing import GroupWriter, writing
from app.settings import Settings, get_settings

log = logging.getLogger("handover.server")

FRONTEND_DIR = resource_root() / "frontend"
IMPORT_MAX_BODY_BYTES = 256 * 1024 * 1024  # a whole session export
DEMO_SESSION_NAME = "Demo session"
# Reads may wait on the write gate while holding their connection: one per request thread.
READ_POOL_SIZE = 48


def _in_memory(url: str) -> bool:
    """An in-memory SQLite database: one shared connection, so one engine for everything."""
    from sqlalchemy.engine import make_url

    parsed = make_url(url)
    return parsed.get_backend_name() == "sqlite" and parsed.database in (None, "", ":memory:")


def viser_client_dir() -> Path:
    """viser's prebuilt browser client inside the installed wheel."""
    import viser

    return Path(viser.__file__).resolve().parent / "client" / "build"


class BodyLimit:
    """ASGI middleware: 413 for request bodies above the limit (declared or streamed)."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(
        self,
        scope: dict[str, Any],
        receive: Callable[[], Awaitable[Any]],
        send: Callable[[Any], Awaitable[None]],
    ) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = (
            IMPORT_MAX_BODY_BYTES if scope.get("path") == "/api/sessions/import" else self.max_bytes
        )
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await _too_large(send, limit)
            return
        seen = 0

        async def limited_receive() -> Any:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:  # FastAPI passes an HTTPException through as it is
                    raise HTTPException(413, f"body: the request body is larger than {limit} bytes")
            return message

        await self.app(scope, limited_receive, send)


async def _too_large(send: Callable[[Any], Awaitable[None]], limit: int) -> None:
    body = json.dumps({"detail": f"body: the request body is larger than {limit} bytes"}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class CachedStaticFiles(StaticFiles):
    """Static files with a Cache-Control header (viser's client changes only with its pinned
    version, so browsers need not revalidate it for every replay)."""

    def __init__(self, *, directory: Path, max_age_s: int, html: bool = False) -> None:
        super().__init__(directory=directory, html=html)
        self.max_age_s = max_age_s

    async def get_response(self, path: str, scope: Any) -> Any:
        response = await super().get_response(path, scope)
        response.headers.setdefault("Cache-Control", f"public, max-age={self.max_age_s}")
        return response


VIEWER_MAX_AGE_S = 86_400


def _bootstrap(settings: Settings, make_db: Any, *, demo: bool) -> str | None:
    """Admin credential (print a generated token once) and the demo session; returns the
    demo session's join path when it was created now (`handover serve` prints the link
    once it knows the address it bound, app.cli_server)."""
    with writing(make_db) as db:
        token = tokens.ensure_admin_token(db, settings.admin_token)
        if token is not None:
            print(
                f"handover: admin token (shown once, stored hashed): {token}",
                file=sys.stderr,
                flush=True,
            )
        if demo and not db.scalar(select(func.count()).select_from(models.LearningSession)):
            session = create_session(db, name=DEMO_SESSION_NAME, config=SessionConfig())
            print(
                f"handover: {DEMO_SESSION_NAME} (id {session.id}) created",
                file=sys.stderr,
                flush=True,
            )
            return f"/ui/join.html?session={session.id}&code={session.join_code}"
    return None


def create_app(
    settings: Settings | None = None,
    *,
    migrate: bool = True,
    demo: bool = False,
    run_orchestrator: bool = True,
    lock: ServerLock | None = None,
) -> FastAPI:
    """The application. `migrate` applies Alembic migrations at start-up; `demo` creates
    the demo session in an empty database; `run_orchestrator` runs trials and refits.

    A server that runs the orchestrator takes the database's server lock before anything
    else at start-up (one server per database: app.services.server_lock), and is refused
    when another server has it. `lock` is one the caller already holds (`handover serve`
    takes it before uvicorn starts, so that a refusal is one line, not a traceback); the
    caller keeps it and releases it. Apps without the orchestrator (tests, on shared
    databases) take no lock."""
    settings = settings or get_settings()
    store = Storage(settings.storage_location())

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        held: ServerLock | None = None
        if run_orchestrator and lock is None:
            base = settings.public_url or f"http://{settings.host}:{settings.port}"
            description = server_lock.holder_description("handover server", base)
            try:
                held = server_lock.acquire(settings.database_url, description, store.local_root)
            except ServerAlreadyRunningError as exc:
                log.error("%s; this server changed nothing and does not start", exc.message)
                raise
        try:
            async with running(app):
                yield
        finally:
            if held is not None:
                held.release()

    @asynccontextmanager
    async def running(app: FastAPI) -> AsyncIterator[None]:
        if migrate:
            upgrade_to_head(settings.database_url)
        # Writes, under the write gate. Raters' answers have an engine of their own whose
        # commits are fsynced (an acknowledged rating survives a power cut); the server's
        # other writes (trial states, fits) need only survive a crash of this process.
        engine = make_engine(settings.database_url, sqlite_synchronous="NORMAL")
        answer_engine = (
            engine
            if _in_memory(settings.database_url)
            else make_engine(settings.database_url, pool_size=1)
        )
        read_engine = (
            engine
            if _in_memory(settings.database_url)
            else make_engine(
                settings.database_url, sqlite_immediate=False, pool_size=READ_POOL_SIZE
            )
        )
        make_db = make_sessionmaker(engine)
        if store.local_root is not None:
            store.local_root.mkdir(parents=True, exist_ok=True)
        app.state.demo_join_path = _bootstrap(settings, make_db, demo=demo)
        make_read_db = make_sessionmaker(read_engine)
        orchestrator = Orchestrator(
            make_db,
            store=store,
            workers=settings.worker_processes,
            max_attempts=settings.max_trial_attempts,
            make_read_db=make_read_db,
            trial_pool_factory=(
                None
                if settings.ray_address is None
                else functools.partial(RayExecutor, settings.ray_address)
            ),
            lease_s=settings.trial_lease_s,
        )
        app.state.make_db = make_db
        app.state.make_read_db = make_read_db
        app.state.rater_cache = {}  # token hash -> rater (app.api.deps)
        app.state.holds = HoldBook()  # items held for raters, in this process's memory
        app.state.pair_secret = secrets.token_bytes(32)  # signs pair replay URLs
        app.state.settings = settings
        app.state.storage = store
        app.state.orchestrator = orchestrator
        answer_writer = GroupWriter(make_sessionmaker(answer_engine), expected=(DomainError,))
        app.state.answer_writer = answer_writer  # raters' answers, committed in groups
        answer_writer.start()
        if run_orchestrator:
            await orchestrator.start()
        try:
            yield
        finally:
            await orchestrator.stop()
            await asyncio.to_thread(answer_writer.stop)
            engine.dispose()
            for other in (read_engine, answer_engine):
                if other is not engine:
                    other.dispose()

    app = FastAPI(
        title="Handover Lab",
        version="0.1.0",
        lifespan=lifespan,
        description="Rate simulated robot-to-human handovers; the ratings teach "
        "the robot (Kupcsik, Hsu, Lee).",
        docs_url=None,  # served from this server by app.api.api_docs, not from a CDN
        redoc_url=None,  # ReDoc is off (docs/server.md)
    )
    install_error_handlers(app)
    access_log.install()  # no join code in the access log
    app.state.join_limiter = JoinLimiter(  # wrong join codes, per address and per session
        per_address=settings.join_failures_per_minute_per_address,
        per_session=settings.join_failures_per_minute_per_session,
    )
    for module in (sessions, learning, feedback, trials, exports, dashboard, login):
        app.include_router(module.router)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    # its duration includes the body limit
    app.add_middleware(ServerTiming, slow_s=settings.slow_request_s)
    app.add_middleware(SecurityHeaders)  # outermost: on every response, errors included

    @app.get("/api/health", tags=["health"])
    def health() -> dict[str, str]:
        return {"status": "ok"}

    api_docs.install(app, FRONTEND_DIR / "vendor" / "swagger-ui")
    client = viser_client_dir()
    if client.is_dir():
        app.mount(
            "/viewer",
            CachedStaticFiles(directory=client, html=True, max_age_s=VIEWER_MAX_AGE_S),
            name="viewer",
        )
    if FRONTEND_DIR.is_dir():
        app.mount("/ui", StaticFiles(directory=FRONTEND_DIR, html=True), name="frontend")

        @app.get("/", include_in_schema=False)
        def home() -> RedirectResponse:
            return RedirectResponse("/ui/")

    return app
