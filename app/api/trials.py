"""Trial routes: details, the force curve, replays (single and A|B pair)."""

from __future__ import annotations

import asyncio
import hmac
from typing import Literal

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse, Response
from sqlalchemy import select

from app.api import schemas, views
from app.api.deps import (
    Caller,
    CallerDep,
    DbDep,
    OrchestratorDep,
    StorageDep,
    check_session_access,
    get_trial_or_404,
)
from app.api.responses import BY_ID, ROLE, binary, errors
from app.api.schemas import IdPath
from app.db import models
from app.services import replays
from app.services.protocol import named_params
from app.services.simulation import InfrastructureError
from app.services.storage import Storage

router = APIRouter(prefix="/api", tags=["trials"])

# Replay files never change once written: cache them for a year, revalidate by ETag.
REPLAY_HEADERS = {"Cache-Control": "public, max-age=31536000, immutable"}
VISER_MEDIA_TYPE = "application/octet-stream"
# What every route about a trial's files may answer besides its own refusals: the trial is
# not done or failed (409), its file is missing (404), unreadable or being re-simulated (503).
_FILES = (*BY_ID, 409, 503)
_FILES_WHY = {
    409: "the trial is not done, or failed: it has no replay",
    404: "no such trial, or its file is missing",
}
_PAIR_WHY = {**_FILES_WHY, 422: "not ids in range, the same trial twice, or trials of two sessions"}


@router.get("/trials/{trial_id}", response_model=schemas.TrialOut, responses=errors(*ROLE, *BY_ID))
def trial_detail(trial_id: IdPath, db: DbDep, caller: CallerDep) -> schemas.TrialOut:
    """Parameters with units, contexts, outcome metrics, latent reward, feedback received.

    A rater sees only its own feedback and no latent reward (made from everyone's
    answers): raters judge blind to each other."""
    trial = get_trial_or_404(db, trial_id)
    check_session_access(caller, trial.session_id)
    policy = db.get_one(models.PolicyVersion, trial.policy_version_id)
    blind = caller.rater is not None
    latest = (
        None
        if blind
        else db.scalar(
            select(models.LatentReward)
            .join(models.RewardFit, models.RewardFit.id == models.LatentReward.reward_fit_id)
            .where(models.LatentReward.trial_id == trial.id)
            .order_by(models.RewardFit.id.desc())
            .limit(1)
        )
    )
    brief = views.trial_brief(trial)
    return schemas.TrialOut(
        id=trial.id,
        session_id=trial.session_id,
        index_in_session=trial.index_in_session,
        batch_index=trial.batch_index,
        policy_version=policy.version,
        state=trial.state,
        seed=trial.seed,
        context_true_m_per_s=trial.context_true_m_per_s,
        context_estimated_m_per_s=trial.context_estimated_m_per_s,
        params=None
        if trial.params is None
        else [
            schemas.ParamOut(name=name, unit=unit, value=value)
            for name, unit, value in named_params(list(trial.params))
        ],
        metrics=trial.metrics,
        error=trial.error,
        attempts=trial.attempts,
        created_at=trial.created_at,
        started_at=trial.started_at,
        finished_at=trial.finished_at,
        replay_url=brief.replay_url,
        force_url=brief.force_url,
        latent_reward_mean=None if latest is None else latest.mean,
        latent_reward_std=None if latest is None else latest.std,
        feedback=views.feedback_rows(
            db, trial.id, only_rater=None if caller.rater is None else caller.rater.id
        ),
    )


def _done_trial(db: DbDep, trial_id: int, caller: Caller | None = None) -> models.Trial:
    """The trial, done; with a caller, one of the caller's sessions (checked first, so a
    rater learns nothing of other sessions' trials)."""
    trial = get_trial_or_404(db, trial_id)
    if caller is not None:
        check_session_access(caller, trial.session_id)
    if trial.state != "done":
        raise HTTPException(409, f"trial {trial_id} is {trial.state}: it has no replay yet")
    return trial


def _file(store: Storage, trial: models.Trial, kind: Literal["trajectory", "replay"]) -> str:
    """The storage key of the trial's own trajectory or replay, there in `store`
    (`app.services.storage`): a stored key outside the root is answered as a missing file."""
    stored = trial.trajectory_path if kind == "trajectory" else trial.replay_path
    try:
        there = stored is not None and store.is_file(stored)
    except OSError as exc:  # a store that cannot be reached
        raise HTTPException(503, f"could not read the {kind} of trial {trial.id}: {exc}") from exc
    if there:
        assert stored is not None
        return stored
    if stored is None and trial.error:
        raise HTTPException(409, f"trial {trial.id} has no replay: {trial.error}")
    if stored is None:
        raise HTTPException(
            503,
            f"trial {trial.id} has no replay yet: the server is "
            "re-simulating it from its seed (an imported trial)",
            headers={"Retry-After": "5"},
        )
    raise HTTPException(404, f"the {kind} file of trial {trial.id} is missing")


def _replay_response(store: Storage, key: str) -> Response:
    """A stored replay: from a local folder as a file (ETag, ranges), from any other store
    as its bytes (replays never change, so both are cached for a year)."""
    path = store.local_file(key)
    if path is not None:
        return FileResponse(path, media_type=VISER_MEDIA_TYPE, headers=REPLAY_HEADERS)
    try:
        data = store.read(key)
    except FileNotFoundError as exc:
        raise HTTPException(404, f"the replay {key} is missing") from exc
    except OSError as exc:
        raise HTTPException(503, f"could not read the replay {key}: {exc}") from exc
    return Response(data, media_type=VISER_MEDIA_TYPE, headers=REPLAY_HEADERS)


@router.get(
    "/trials/{trial_id}/force",
    response_model=schemas.ForceOut,
    responses=errors(*ROLE, *_FILES, why=_FILES_WHY),
)
def trial_force(
    trial_id: IdPath, db: DbDep, caller: CallerDep, store: StorageDep
) -> schemas.ForceOut:
    """The person's pull on the bottle over time (30 Hz) with contact and release marked."""
    trial = _done_trial(db, trial_id, caller)
    try:
        return schemas.ForceOut(**replays.force_curve(store, _file(store, trial, "trajectory")))
    except (OSError, KeyError, ValueError) as exc:
        raise HTTPException(503, f"could not read the force of trial {trial_id}: {exc}") from exc


@router.get(
    "/trials/{trial_id}/replay.viser",
    response_class=Response,
    responses={
        **binary(VISER_MEDIA_TYPE, "the replay, for viser's client"),
        **errors(*_FILES, why=_FILES_WHY),
    },
)
def trial_replay(trial_id: IdPath, db: DbDep, store: StorageDep) -> Response:
    """The trial's 3D replay for viser's client (no token: the client fetches it itself)."""
    trial = _done_trial(db, trial_id)
    return _replay_response(store, _file(store, trial, "replay"))


@router.get(
    "/pairs/{trial_a}/{trial_b}/replay.viser",
    response_class=Response,
    responses={
        **binary(VISER_MEDIA_TYPE, "the A|B replay, for viser's client"),
        **errors(403, *_FILES, why={**_PAIR_WHY, 403: "sig is not the server's for this pair"}),
    },
)
async def pair_replay(
    trial_a: IdPath,
    trial_b: IdPath,
    request: Request,
    db: DbDep,
    store: StorageDep,
    orchestrator: OrchestratorDep,
    sig: str = "",
) -> Response:
    """A (left) and B (right) side by side on one clock; built once, then cached. The URL
    comes signed from `/next` (viser's client cannot send a token)."""
    if trial_a == trial_b:
        raise HTTPException(422, "trial_a and trial_b must differ")
    expected = views.pair_signature(request.app.state.pair_secret, trial_a, trial_b)
    if not hmac.compare_digest(sig.encode(), expected.encode()):  # bytes: any characters
        raise HTTPException(
            403,
            "sig: this pair's replay URL must come from the server (GET /api/sessions/{id}/next)",
        )
    a, b = _done_trial(db, trial_a), _done_trial(db, trial_b)
    if a.session_id != b.session_id:
        raise HTTPException(422, "the two trials belong to different sessions")
    key = replays.pair_key(trial_a, trial_b)
    if not await asyncio.to_thread(store.is_file, key):
        try:
            sources = await asyncio.to_thread(
                lambda: (_file(store, a, "trajectory"), _file(store, b, "trajectory"))
            )
            await orchestrator.build_pair(*sources, key)
        except (OSError, InfrastructureError) as exc:
            raise HTTPException(503, f"could not build the pair replay: {exc}") from exc
    return await asyncio.to_thread(_replay_response, store, key)


def _view_out(store: Storage, trajectories: list[str], out: str) -> schemas.ReplayViewOut:
    """The view, computed or read from the key `out`; a missing or unreadable trajectory is
    a 503 naming the file, not a 500."""
    try:
        return schemas.ReplayViewOut.model_validate(replays.replay_view(store, trajectories, out))
    except (OSError, KeyError, ValueError) as exc:
        raise HTTPException(503, f"could not compute the replay's view: {exc}") from exc


@router.get(
    "/trials/{trial_id}/view",
    response_model=schemas.ReplayViewOut,
    responses=errors(*ROLE, *_FILES, why=_FILES_WHY),
)
def trial_view(
    trial_id: IdPath, db: DbDep, caller: CallerDep, store: StorageDep
) -> schemas.ReplayViewOut:
    """How to show the trial's replay: camera, events on its clock, the watch time."""
    trial = _done_trial(db, trial_id, caller)
    return _view_out(store, [_file(store, trial, "trajectory")], replays.view_key(trial_id))


@router.get(
    "/pairs/{trial_a}/{trial_b}/view",
    response_model=schemas.ReplayViewOut,
    responses=errors(*ROLE, *_FILES, why=_PAIR_WHY),
)
def pair_view(
    trial_a: IdPath, trial_b: IdPath, db: DbDep, caller: CallerDep, store: StorageDep
) -> schemas.ReplayViewOut:
    """How to show the A|B replay of two trials of one session (A first)."""
    if trial_a == trial_b:
        raise HTTPException(422, "trial_a and trial_b must differ")
    a, b = _done_trial(db, trial_a, caller), _done_trial(db, trial_b, caller)
    if a.session_id != b.session_id:
        raise HTTPException(422, "the two trials belong to different sessions")
    return _view_out(
        store,
        [_file(store, a, "trajectory"), _file(store, b, "trajectory")],
        replays.view_key(trial_a, trial_b),
    )
