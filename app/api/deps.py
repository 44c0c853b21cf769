"""FastAPI dependencies: the database session and who is calling (admin or rater).

The dependencies are `async def`: FastAPI runs every sync dependency in its thread pool,
one hop each, which cost more than the work on the answer path. Authentication needs the
database only for a token it has not seen yet (raters are cached), and then asks it in the
thread pool; a known rater costs no hop and no query.

`Authorization: Bearer <token>`: the admin token (the setting, or the one generated at first
start) or a rater's token. No token: 401. Admin-only routes answer 403 to raters; a rater
reaches only its own session (403 otherwise). FastAPI's `HTTPBearer` reads the header, so
the OpenAPI schema declares the scheme (Swagger's "Authorize" sends the token); it never
answers itself (`auto_error=False`): the refusals and their messages are the ones below.
Without the header, the pages' httpOnly cookie that `X-Handover-Caller` names is the token
(app.api.cookies).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session, sessionmaker

from app.api import cookies
from app.db import models
from app.services import tokens
from app.services.holds import HoldBook
from app.services.orchestrator import Orchestrator
from app.services.sessions import Bounds
from app.services.storage import Storage
from app.services.writing import GroupWriter, writing
from app.settings import Settings


def get_db(request: Request) -> Iterator[Session]:
    """A READ session (deferred transactions, never waits for writers)."""
    db: Session = request.app.state.make_read_db()
    try:
        yield db
    finally:
        db.close()


class Writer:
    """`with writer() as db:` — a writer session under the process-wide write gate."""

    def __init__(self, make_db: sessionmaker[Session]) -> None:
        self._make_db = make_db

    def __call__(self) -> AbstractContextManager[Session]:
        return writing(self._make_db)


async def get_writer(request: Request) -> Writer:
    return Writer(request.app.state.make_db)


async def get_answer_writer(request: Request) -> GroupWriter:
    """The group writer that commits raters' answers (app.services.writing)."""
    answers: GroupWriter = request.app.state.answer_writer
    return answers


async def get_holds(request: Request) -> HoldBook:
    """The items held for raters (app.services.holds)."""
    holds: HoldBook = request.app.state.holds
    return holds


async def get_settings_dep(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


async def get_storage(request: Request) -> Storage:
    """Where the trials' files are kept (app.services.storage)."""
    store: Storage = request.app.state.storage
    return store


async def get_orchestrator(request: Request) -> Orchestrator:
    orchestrator: Orchestrator = request.app.state.orchestrator
    return orchestrator


DbDep = Annotated[Session, Depends(get_db)]
WriterDep = Annotated[Writer, Depends(get_writer)]
AnswersDep = Annotated[GroupWriter, Depends(get_answer_writer)]
HoldsDep = Annotated[HoldBook, Depends(get_holds)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
OrchestratorDep = Annotated[Orchestrator, Depends(get_orchestrator)]
StorageDep = Annotated[Storage, Depends(get_storage)]


@dataclass(frozen=True)
class Caller:
    """Who made the request: the admin (rater None) or one rater."""

    rater: models.Rater | None

    @property
    def is_admin(self) -> bool:
        return self.rater is None


bearer = HTTPBearer(
    auto_error=False,
    scheme_name="BearerToken",
    description=(
        "The admin token (HANDOVER_ADMIN_TOKEN, or the one `handover serve` prints at first "
        "start) or a rater's token (POST /api/sessions/{id}/raters answers it once). "
        "The pages send none: they name an httpOnly cookie that POST /api/login or a "
        "cookie join set, in the header X-Handover-Caller."
    ),
)
# The token of `Authorization: Bearer <token>` (stripped), None without one.
BearerDep = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]


async def optional_caller(request: Request, credentials: BearerDep) -> Caller | None:
    """The caller if a valid token came with the request, None without any token.

    Async: a known rater (the common caller) is found in the cache without a thread hop;
    only an unknown token is looked up in the database, in the thread pool. The
    `require_*` dependencies call it directly (one dependency per route, not a chain)."""
    if credentials is not None:
        return await caller_for_token(request, credentials.credentials)
    if request.headers.get("authorization"):
        raise HTTPException(401, "the Authorization header must be 'Bearer <token>'")
    from_cookie = cookies.cookie_token(request)  # a page's cookie, if the request names one
    if from_cookie is None:
        return None
    named, token = from_cookie
    caller = await caller_for_token(request, token)
    cookies.check_cookie_holder(
        named,
        admin=caller.is_admin,
        session_id=None if caller.rater is None else caller.rater.session_id,
    )
    return caller


async def caller_for_token(request: Request, token: str) -> Caller:
    """The admin or the rater whose token this is; 401 for an unknown token."""
    settings: Settings = request.app.state.settings
    if settings.admin_token and tokens.same_token(token, _admin_digest(settings.admin_token)):
        return Caller(None)
    digest = tokens.hash_token(token)
    cache: dict[str, models.Rater] = request.app.state.rater_cache
    rater = cache.get(digest)
    if rater is not None:
        return Caller(rater)
    return await run_in_threadpool(_caller_from_db, request, token, digest)


@functools.lru_cache(maxsize=4)
def _admin_digest(admin_token: str) -> str:
    return tokens.hash_token(admin_token)


def _caller_from_db(request: Request, token: str, digest: str) -> Caller:
    """A token the rater cache does not hold (`digest`: its hash), asked of the database."""
    with request.app.state.make_read_db() as db:
        rater = _remember_rater(request, db, token, digest)  # raters are the common caller
        if rater is not None:
            return Caller(rater)
        if tokens.is_admin_token(db, token):
            return Caller(None)
    raise HTTPException(401, "unknown token")


RATER_CACHE_SIZE = 10_000


def _remember_rater(request: Request, db: Session, token: str, digest: str) -> models.Rater | None:
    """The token's rater from the database; a found one is cached under `digest` (a rater
    row never changes or goes away), so its later requests cost no query."""
    rater = tokens.rater_for_token(db, token)
    if rater is not None:
        cache: dict[str, models.Rater] = request.app.state.rater_cache
        db.expunge(rater)  # readable after this session closes, in any thread
        if len(cache) >= RATER_CACHE_SIZE:
            cache.clear()
        cache[digest] = rater
    return rater


async def require_caller(request: Request, credentials: BearerDep) -> Caller:
    caller = await optional_caller(request, credentials)
    if caller is None:
        raise HTTPException(
            401,
            "this route needs 'Authorization: Bearer <token>'",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return caller


async def require_admin(request: Request, credentials: BearerDep) -> Caller:
    caller = await require_caller(request, credentials)
    if not caller.is_admin:
        raise HTTPException(403, "only the admin may do this")
    return caller


async def require_rater(request: Request, credentials: BearerDep) -> models.Rater:
    caller = await require_caller(request, credentials)
    if caller.rater is None:
        raise HTTPException(
            403,
            "this route answers as a rater: use a rater's token "
            "(POST /api/sessions/{id}/raters makes one)",
        )
    return caller.rater


OptionalCallerDep = Annotated[Caller | None, Depends(optional_caller)]
CallerDep = Annotated[Caller, Depends(require_caller)]
AdminDep = Annotated[Caller, Depends(require_admin)]
RaterDep = Annotated[models.Rater, Depends(require_rater)]


def check_session_access(caller: Caller, session_id: int) -> None:
    """403 if a rater asks about a session that is not its own."""
    if caller.rater is not None and caller.rater.session_id != session_id:
        raise HTTPException(403, "this rater belongs to another session")


def session_bounds(settings: Settings) -> Bounds:
    """The server's bounds on open sessions and queued trials, from its settings."""
    return Bounds(settings.max_open_sessions, settings.max_queued_trials)


def get_session_or_404(db: Session, session_id: int) -> models.LearningSession:
    session = db.get(models.LearningSession, session_id)
    if session is None:
        raise HTTPException(404, f"session {session_id} does not exist")
    return session


def get_trial_or_404(db: Session, trial_id: int) -> models.Trial:
    trial = db.get(models.Trial, trial_id)
    if trial is None:
        raise HTTPException(404, f"trial {trial_id} does not exist")
    return trial
