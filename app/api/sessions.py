"""Session routes: create, list, status, join, next item, admin actions (the learning
curve and the policies: app/api/learning.py)."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, HTTPException, Request, Response
from sqlalchemy import select

from app.api import cookies, schemas, views
from app.api.deps import (
    AdminDep,
    CallerDep,
    DbDep,
    HoldsDep,
    OptionalCallerDep,
    OrchestratorDep,
    SettingsDep,
    StorageDep,
    WriterDep,
    check_session_access,
    get_session_or_404,
    session_bounds,
)
from app.api.join_limits import JoinLimiter
from app.api.responses import BODY, BY_ID, OPTIONAL_TOKEN, ROLE, TOKEN, errors
from app.api.schemas import IdPath
from app.db import models
from app.services import sessions, synthetic, tasks, tokens, watching
from app.services.session_config import SessionConfig

router = APIRouter(prefix="/api/sessions", tags=["sessions"])


@router.post(
    "",
    status_code=201,
    response_model=schemas.SessionOut,
    responses=errors(
        *ROLE,
        *BODY,
        409,
        why={409: "the server's bounds on open sessions or queued trials are reached"},
    ),
)
def create_session(
    body: schemas.SessionCreate,
    writer: WriterDep,
    _: AdminDep,
    orchestrator: OrchestratorDep,
    settings: SettingsDep,
) -> schemas.SessionOut:
    """Create a learning session (admin). `{"name": ...}` alone gives the paper's protocol.
    409 past the server's bounds on open sessions and queued trials."""
    with writer() as db:
        sessions.check_room(db, session_bounds(settings), new_trials=body.config.n_initial_trials)
        session = sessions.create_session(db, name=body.name, config=body.config)
    orchestrator.wake()
    return views.session_out(session, admin=True)


@router.get(
    "",
    response_model=list[schemas.SessionOut],
    responses=errors(*TOKEN),
    openapi_extra=OPTIONAL_TOKEN,
)
def list_sessions(db: DbDep, caller: OptionalCallerDep) -> list[schemas.SessionOut]:
    """All sessions (names and states are public; join codes only for the admin)."""
    rows = db.scalars(select(models.LearningSession).order_by(models.LearningSession.id))
    admin = caller is not None and caller.is_admin
    return [views.session_out(s, admin=admin) for s in rows]


@router.api_route(
    "/import", methods=["GET", "HEAD", "PUT", "PATCH", "DELETE", "OPTIONS"], include_in_schema=False
)
def import_other_methods() -> None:
    """405 for `/api/sessions/import` but POST (app/api/exports.py): without this route,
    the status route below takes "import" for a session id and answers a 422."""
    raise HTTPException(405, "Method Not Allowed", headers={"Allow": "POST"})


@router.get(
    "/{session_id}", response_model=schemas.SessionStatusOut, responses=errors(*ROLE, *BY_ID)
)
def session_status(
    session_id: IdPath, db: DbDep, caller: CallerDep, orchestrator: OrchestratorDep
) -> schemas.SessionStatusOut:
    """Status: current policy version, batch progress, counts, refit state."""
    check_session_access(caller, session_id)
    session = get_session_or_404(db, session_id)
    refitting = orchestrator.is_refitting(session_id)
    st = sessions.status(db, session, refitting=refitting)
    base = views.session_out(session, admin=caller.is_admin)
    progress = views.progress_of(
        st.config, st.progress, st.policy_version, st.trial_counts, refitting=st.refitting
    )
    return schemas.SessionStatusOut(
        **base.model_dump(),
        progress=progress,
        trial_counts=st.trial_counts,
        feedback_counts=st.feedback_counts,
        n_raters=st.n_raters,
        n_fits=st.n_fits,
        last_refit_error=orchestrator.last_refit_error.get(session_id),
    )


@router.post(
    "/{session_id}/raters",
    status_code=201,
    response_model=schemas.RaterOut,
    responses=errors(
        *ROLE,
        *BY_ID,
        *BODY,
        409,
        429,
        why={
            401: "no join_code and no admin token, or an unknown token",
            403: "join_code does not match this session, or a cookie join from another site",
            409: "the session has its max_raters raters (joining by code)",
            429: "too many wrong join codes from this address or to this session",
        },
    ),
    openapi_extra=OPTIONAL_TOKEN,
)
def join_session(
    session_id: IdPath,
    body: schemas.RaterCreate,
    request: Request,
    response: Response,
    db: DbDep,
    writer: WriterDep,
    caller: OptionalCallerDep,
) -> schemas.RaterOut:
    """A new rater (admin, or anyone with the session's join code). The token is shown once,
    or with `cookie: true` set as the page's httpOnly cookie instead (app/api/cookies.py).

    Wrong or missing codes are rate-limited per address and per session (429 with
    Retry-After, app/api/join_limits.py); a join code makes at most the session's
    `max_raters` raters (the admin may add more)."""
    if body.cookie:
        cookies.check_same_origin(request)  # before anything is made
    session = get_session_or_404(db, session_id)
    admin = caller is not None and caller.is_admin
    if not admin:
        address = request.client.host if request.client is not None else "unknown"
        limiter: JoinLimiter = request.app.state.join_limiter
        wait = limiter.retry_after_s(address, session_id)
        if wait is not None:
            whose = "from this address" if wait[1] == "address" else "to this session"
            raise HTTPException(
                429,
                f"too many wrong join codes {whose}: try again in {wait[0]} s",
                headers={"Retry-After": str(wait[0])},
            )
        if body.join_code is None or not tokens.same_token(
            body.join_code, tokens.hash_token(session.join_code)
        ):
            limiter.failed(address, session_id)
            if body.join_code is None:
                raise HTTPException(401, "joining needs the session's join_code or the admin token")
            raise HTTPException(403, "join_code does not match this session")
    cap = None if admin else SessionConfig.model_validate(session.config).max_raters
    with writer() as wdb:
        rater, token = sessions.add_rater(wdb, session=session, name=body.name, max_raters=cap)
    if body.cookie:
        cookies.set_token_cookie(response, request, cookies.CookieCaller(session.id), token)
    return schemas.RaterOut(
        id=rater.id, name=rater.name, session_id=session.id, token=None if body.cookie else token
    )


@router.get("/{session_id}/next", response_model=schemas.NextOut, responses=errors(*ROLE, *BY_ID))
def next_item(
    session_id: IdPath,
    request: Request,
    db: DbDep,
    holds: HoldsDep,
    caller: CallerDep,
    settings: SettingsDep,
    store: StorageDep,
    orchestrator: OrchestratorDep,
    response: Response,
) -> schemas.NextRate | schemas.NextCompare | schemas.NextWait:
    """What the calling rater should judge next (held for it for `hold_seconds`).

    Only reads the database (the hold is kept in memory), so it never waits for a write."""
    check_session_access(caller, session_id)
    if caller.rater is None:
        raise HTTPException(403, "next answers a rater: use a rater's token")
    session = get_session_or_404(db, session_id)
    refitting = orchestrator.is_refitting(session_id)
    item = tasks.next_item(
        db,
        holds=holds,
        session=session,
        rater=caller.rater,
        hold_seconds=settings.hold_seconds,
        refitting=refitting,
    )
    progress = views.progress_out(db, session, refitting=refitting)
    if isinstance(item, tasks.Wait):
        response.headers["Retry-After"] = str(int(np.ceil(item.retry_after_s)))
        return schemas.NextWait(
            reason=item.reason,
            message=item.message,
            retry_after_s=item.retry_after_s,
            progress=progress,
        )
    trial = views.trial_brief_of(db, item.trial_id)
    secret: bytes = request.app.state.pair_secret
    upcoming = views.upcoming_out(item.upcoming, secret)
    gate = SessionConfig.model_validate(session.config).watch_gate
    shown = (
        (item.trial_id,) if item.other_trial_id is None else (item.other_trial_id, item.trial_id)
    )
    watch = watching.watch_s_of(db, store, shown)
    # the answer routes read the watch time and the gate from the hold (no database work)
    holds.set_watch(caller.rater.id, item.kind, item.trial_id, item.other_trial_id, watch, gate)
    if item.kind == "rate":
        return schemas.NextRate(
            trial=trial,
            progress=progress,
            upcoming=upcoming,
            view_url=views.view_url(item.trial_id, None),
            watch_gate=gate,
            watch_s=watch,
        )
    assert item.other_trial_id is not None
    earlier = views.trial_brief_of(db, item.other_trial_id)
    return schemas.NextCompare(
        trial_a=earlier,
        trial_b=trial,
        replay_url=views.pair_url(secret, earlier.id, trial.id),
        progress=progress,
        upcoming=upcoming,
        watch_gate=gate,
        view_url=views.view_url(item.trial_id, earlier.id),
        watch_s=watch,
    )


@router.post(
    "/{session_id}/refit",
    status_code=202,
    response_model=schemas.RefitOut,
    responses=errors(*ROLE, *BY_ID),
)
async def force_refit(
    session_id: IdPath, db: DbDep, _: AdminDep, orchestrator: OrchestratorDep
) -> schemas.RefitOut:
    """Admin: refit the reward model and the policy now, on the feedback so far."""
    get_session_or_404(db, session_id)
    started, message = await orchestrator.force_refit(session_id)
    return schemas.RefitOut(started=started, message=message)


@router.post(
    "/{session_id}/synthetic-rater",
    response_model=schemas.SyntheticRaterOut,
    responses=errors(*ROLE, *BY_ID, *BODY),
)
def synthetic_rater(
    session_id: IdPath,
    db: DbDep,
    writer: WriterDep,
    holds: HoldsDep,
    _: AdminDep,
    settings: SettingsDep,
    orchestrator: OrchestratorDep,
    body: schemas.SyntheticRaterIn | None = None,
) -> schemas.SyntheticRaterOut:
    """Admin: let the session's synthetic rater answer every open item (to watch the loop
    turn, or to demonstrate it). Its answers are stored like anyone's."""
    get_session_or_404(db, session_id)
    body = body or schemas.SyntheticRaterIn()
    db.close()  # the answers are written one by one below; no read connection held
    run = synthetic.answer_open_items(
        writer,
        holds,
        session_id,
        max_answers=body.max_answers,
        seed=body.seed,
        hold_seconds=settings.hold_seconds,
    )
    orchestrator.check_session(session_id)
    return schemas.SyntheticRaterOut(
        rater_id=run.rater_id,
        answers=run.answers,
        scores=run.scores,
        preferences=run.preferences,
        skips=run.skips,
        reason=run.reason,
    )


@router.post(
    "/{session_id}/state",
    response_model=schemas.SessionOut,
    responses=errors(
        *ROLE,
        *BY_ID,
        *BODY,
        409,
        why={409: "reopening a finished session passes the server's bounds"},
    ),
)
def set_state(
    session_id: IdPath,
    body: schemas.StateIn,
    db: DbDep,
    writer: WriterDep,
    _: AdminDep,
    orchestrator: OrchestratorDep,
    settings: SettingsDep,
) -> schemas.SessionOut:
    """Admin: pause, resume or finish the session. Reopening a finished one is bounded as
    creating one is (409 past the open sessions or queued trials allowed)."""
    get_session_or_404(db, session_id)
    with writer() as wdb:
        session = wdb.get_one(models.LearningSession, session_id)
        sessions.set_state(wdb, session, body.state, session_bounds(settings))
    orchestrator.wake()
    orchestrator.check_session(session_id)
    return views.session_out(session, admin=True)
