"""Feedback routes: scores, preferences, skips, undo. A 2xx means the row is committed.

The routes are async: the answer's database work runs in the group writer's thread
(`app.services.writing.GroupWriter`), which commits the answers waiting at that moment in
one transaction, each in its own savepoint, and only then hands each route its result.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

from fastapi import APIRouter, Request, Response
from sqlalchemy.orm import Session

from app.api import schemas, views
from app.api.deps import (
    AnswersDep,
    HoldsDep,
    OrchestratorDep,
    RaterDep,
    SettingsDep,
    StorageDep,
)
from app.api.responses import BODY, BY_ID, ROLE, Responses, errors
from app.api.schemas import IdPath
from app.db import models
from app.services import feedback, repeats, watching
from app.services.errors import ForbiddenError, NotFoundError
from app.services.feedback import Choice, Stored, Timing
from app.services.holds import Hold, HoldBook
from app.services.writing import GroupWriter

# Every route: a rater's answer about its own session's trials, in a JSON body.
router = APIRouter(
    prefix="/api",
    tags=["feedback"],
    responses=errors(
        *ROLE,
        *BY_ID,
        *BODY,
        409,
        why={
            409: (
                "the trial is not done; the client_id was used for a different answer; with the "
                "watch gate on, the answer came sooner than the replay takes to watch; an undo "
                "with no live answer to withdraw"
            )
        },
    ),
)


# A retry with the client id of a stored answer: 200 and that answer, nothing stored.
_RETRY: Responses = {
    200: {"model": schemas.FeedbackOut, "description": "a retry: the stored answer"}
}


def _out(stored: Stored, response: Response) -> schemas.FeedbackOut:
    """The answer as stored (an undo returns the answer it withdrew: never kind "undo")."""
    response.status_code = 201 if stored.created else 200
    return schemas.FeedbackOut(
        kind=cast(models.AnswerKind, stored.kind),
        id=stored.id,
        created=stored.created,
        trial_id=stored.trial_id,
        other_trial_id=stored.other_trial_id,
        score=stored.score,
        choice=cast(Choice | None, stored.choice),
        submitted_at=stored.submitted_at,
    )


async def _record(
    answers: GroupWriter,
    holds: HoldBook,
    rater: models.Rater,
    orchestrator: OrchestratorDep,
    write: Callable[[Session], Stored],
    *,
    is_answer: bool = True,
) -> Stored:
    """Run the write in the group writer; the error as an HTTP error. Once an answer is
    committed, the rater's hold on the answered item is released (others may now have the
    trial), and the batch may be complete: check it. An undo (`is_answer=False`) does
    neither: the route holds the undone item for its rater again (`post_undo`)."""
    stored = await answers.run(write)
    if is_answer:
        holds.release(rater.id, stored.trial_id, stored.other_trial_id)
        orchestrator.check_session(rater.session_id)
    return stored


def _timing(served: tuple[float, Hold] | None, trial_ids: tuple[int, ...]) -> Timing:
    """The answer's timing from the rater's hold; the watch gate's refusal as a 409."""
    return watching.answer_timing(served, trial_ids)


def _is_repeat(served: tuple[float, Hold] | None) -> bool:
    """Whether the rater's hold on the answered item is a blinded repeat
    (app.services.repeats): its answer is then stored as a repeat."""
    return served is not None and served[1].repeat


def _own_session(db: Session, rater: models.Rater, session_id: int) -> None:
    """404 for an unknown session, 403 for another session than the rater's."""
    if db.get(models.LearningSession, session_id) is None:
        raise NotFoundError(f"session {session_id} does not exist")
    if rater.session_id != session_id:
        raise ForbiddenError("this rater belongs to another session")


@router.post(
    "/trials/{trial_id}/scores",
    status_code=201,
    response_model=schemas.FeedbackOut,
    responses=_RETRY,
)
async def post_score(
    trial_id: IdPath,
    body: schemas.ScoreIn,
    answers: AnswersDep,
    holds: HoldsDep,
    rater: RaterDep,
    orchestrator: OrchestratorDep,
    response: Response,
) -> schemas.FeedbackOut:
    """Score a finished trial 1-10 (a new score replaces the rater's earlier one).

    409 when the session's watch gate is on and the score came sooner after the trial was
    served to the rater than its replay takes to watch (app.services.watching)."""
    served = holds.served(rater.id, "rate", trial_id, None)
    timing = _timing(served, (trial_id,))

    def write(db: Session) -> Stored:
        return feedback.record_score(
            db,
            rater=rater,
            trial_id=trial_id,
            score=body.score,
            client_id=body.client_id,
            commit=False,
            timing=timing,
            repeat=_is_repeat(served),
        )

    return _out(await _record(answers, holds, rater, orchestrator, write), response)


@router.post(
    "/sessions/{session_id}/preferences",
    status_code=201,
    response_model=schemas.FeedbackOut,
    responses=_RETRY,
)
async def post_preference(
    session_id: IdPath,
    body: schemas.PreferenceIn,
    answers: AnswersDep,
    holds: HoldsDep,
    rater: RaterDep,
    orchestrator: OrchestratorDep,
    response: Response,
) -> schemas.FeedbackOut:
    """A (trial_a) or B (trial_b), equal, or can't tell (409 before the pair's replay
    could have been watched, as for scores)."""
    served = holds.served(rater.id, "compare", body.trial_b, body.trial_a)
    timing = _timing(served, (body.trial_a, body.trial_b))

    def write(db: Session) -> Stored:
        _own_session(db, rater, session_id)
        return feedback.record_preference(
            db,
            rater=rater,
            trial_a=body.trial_a,
            trial_b=body.trial_b,
            choice=body.choice,
            client_id=body.client_id,
            commit=False,
            timing=timing,
            repeat=_is_repeat(served),
        )

    return _out(await _record(answers, holds, rater, orchestrator, write), response)


@router.post(
    "/trials/{trial_id}/skips",
    status_code=201,
    response_model=schemas.FeedbackOut,
    responses=_RETRY,
)
async def post_skip(
    trial_id: IdPath,
    body: schemas.SkipIn,
    answers: AnswersDep,
    holds: HoldsDep,
    rater: RaterDep,
    orchestrator: OrchestratorDep,
    response: Response,
) -> schemas.FeedbackOut:
    """Skip a trial (or, with other_trial_id, the comparison of the two)."""
    stored = await _record(
        answers,
        holds,
        rater,
        orchestrator,
        lambda db: feedback.record_skip(
            db,
            rater=rater,
            trial_id=trial_id,
            other_trial_id=body.other_trial_id,
            client_id=body.client_id,
            commit=False,
        ),
    )
    return _out(stored, response)


def _item_of(stored: Stored) -> tuple[str, int, int | None] | None:
    """The item (kind, trial_id, other_trial_id) an undone answer was about, as /next
    serves it (a comparison is held on its B trial), or None."""
    if stored.trial_id is None:
        return None
    if stored.kind == "preference" and stored.other_trial_id is not None:
        return ("compare", stored.other_trial_id, stored.trial_id)
    if stored.kind == "skip" and stored.other_trial_id is not None:
        return ("compare", stored.trial_id, stored.other_trial_id)
    return ("rate", stored.trial_id, None)


@router.post("/sessions/{session_id}/undo", response_model=schemas.FeedbackOut)
async def post_undo(
    session_id: IdPath,
    body: schemas.UndoIn,
    request: Request,
    answers: AnswersDep,
    holds: HoldsDep,
    rater: RaterDep,
    orchestrator: OrchestratorDep,
    settings: SettingsDep,
    store: StorageDep,
    response: Response,
) -> schemas.FeedbackOut:
    """Withdraw the rater's last live answer (it is kept, marked withdrawn). Returns it,
    and holds its item for the rater again, served now: answering it again waits for its
    replay as on first serving (the watch gate)."""
    watch: list[tuple[float | None, bool]] = []
    again_as_repeat: list[bool] = []

    def write(db: Session) -> Stored:
        _own_session(db, rater, session_id)
        stored = feedback.undo_last(db, rater=rater, client_id=body.client_id, commit=False)
        item = _item_of(stored)
        # an undone repeat, or an undone skip of one (the item has a live answer), is asked
        # again as a repeat: its answer must not edit the original
        again_as_repeat.append(
            stored.repeat_of is not None
            or (item is not None and repeats.has_live_answer(db, rater.id, *item))
        )
        if item is not None:
            shown = (item[1],) if item[2] is None else (item[2], item[1])
            watch.append(
                (
                    watching.watch_s_of(db, store, shown),
                    watching.gate_of(db, session_id),
                )
            )
        return stored

    stored = await _record(answers, holds, rater, orchestrator, write, is_answer=False)
    item = _item_of(stored)
    if item is not None:  # the undone item is back with its rater, served again now
        holds.hold(
            rater.session_id,
            rater.id,
            *item,
            settings.hold_seconds,
            repeat=again_as_repeat[0],
        )
        if watch:
            holds.set_watch(rater.id, *item, *watch[0])
    out = _out(stored, response)
    response.status_code = 200
    pair = (
        (stored.trial_id, stored.other_trial_id)
        if stored.kind == "preference"
        else (stored.other_trial_id, stored.trial_id)
        if stored.kind == "skip"
        else (None, None)
    )
    if pair[0] is not None and pair[1] is not None:
        out.replay_url = views.pair_url(request.app.state.pair_secret, pair[0], pair[1])
    return out
