"""Typed request and response bodies of the HTTP API (no ORM objects or arrays leak out)."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Literal

from fastapi import Path
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StrictBool, StrictInt

from app.api import cookies
from app.db.models import AnswerKind, SessionState, TrialState
from app.services.feedback import Choice
from app.services.session_config import SessionConfig
from app.services.tasks import WaitReason
from app.services.text import no_control_characters


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# Row ids fit a signed 64-bit integer (SQLite's INTEGER, PostgreSQL's BIGINT): a larger id
# is a 422 naming the field, not a database overflow.
ID_MAX = 2**63 - 1
RowId = Annotated[StrictInt, Field(ge=1, le=ID_MAX, description="a row id")]
IdPath = Annotated[int, Path(ge=1, le=ID_MAX, description="a row id")]


# Text a person typed or a client made: no control characters (app.services.text).
Text = Annotated[str, AfterValidator(no_control_characters)]


# --------------------------------------------------------------------------- requests


class SessionCreate(Strict):
    name: Text = Field(min_length=1, max_length=200)
    config: SessionConfig = Field(default_factory=lambda: SessionConfig())


class RaterCreate(Strict):
    name: Text = Field(min_length=1, max_length=100)
    join_code: Text | None = Field(default=None, max_length=100)
    cookie: StrictBool = Field(
        default=False,
        description=(
            "the pages' way: set the token as an httpOnly cookie and leave it out of the "
            "answer (app/api/cookies.py)"
        ),
    )


class LoginIn(Strict):
    token: Text = Field(min_length=1, max_length=200, description="an admin or rater token")


def _cookie_caller(value: str) -> str:
    if cookies.parse_caller(value) is None:
        raise ValueError("must be 'admin' or 'rater:<session id>' (an id up to 2^63 - 1)")
    return value


class LogoutIn(Strict):
    caller: Annotated[str, AfterValidator(_cookie_caller)] = Field(
        pattern=r"^(admin|rater:[1-9][0-9]{0,18})$",
        description="whose cookie to clear: 'admin' or 'rater:<session id>'",
    )


class ScoreIn(Strict):
    score: StrictInt = Field(ge=1, le=10, description="1 (worst) to 10 (best), an integer")
    client_id: Text = Field(
        min_length=1,
        max_length=100,
        description="made by the client; a retry with it stores nothing",
    )


class PreferenceIn(Strict):
    trial_a: RowId
    trial_b: RowId
    choice: Choice
    client_id: Text = Field(min_length=1, max_length=100)


class SkipIn(Strict):
    client_id: Text = Field(min_length=1, max_length=100)
    other_trial_id: RowId | None = Field(
        default=None, description="skipping a comparison: the other trial of the pair"
    )


class UndoIn(Strict):
    client_id: Text = Field(min_length=1, max_length=100)


class StateIn(Strict):
    state: SessionState


# --------------------------------------------------------------------------- errors


class ErrorOut(BaseModel):
    """Every error answer but a 422 (FastAPI's own format, kept for clients that read it):
    one sentence saying what was refused and why."""

    detail: str


class FieldError(BaseModel):
    field: str = Field(
        description=(
            "the refused field's dotted path (`config.seed`); `body` for the body as a whole, "
            "`request` for a refusal that names no single field"
        )
    )
    message: str


class ValidationErrorOut(BaseModel):
    """Every 422 (app/api/errors.py): a client can show `detail` as it is, or mark each
    field of a form from `errors`."""

    detail: str = Field(description="`<field>: <message>; ...`, one sentence")
    errors: list[FieldError]


# --------------------------------------------------------------------------- responses


class SessionOut(BaseModel):
    id: int
    name: str
    state: SessionState
    join_code: str | None = Field(description="only shown to the admin")
    created_at: dt.datetime
    config: SessionConfig


class ProgressOut(BaseModel):
    batch_index: int | None
    n_batches: int
    batch_trials: int
    batch_created: int
    batch_finished: int
    batch_failed: int
    batch_need_feedback: int
    batch_complete: bool
    policy_version: int
    refitting: bool
    simulating: bool


class SessionStatusOut(SessionOut):
    progress: ProgressOut
    trial_counts: dict[str, int]
    feedback_counts: dict[str, int]
    n_raters: int
    n_fits: int
    last_refit_error: str | None = Field(
        default=None,
        description="why the last refit failed (it is retried every few "
        "seconds and the session keeps its policy); null after "
        "a refit succeeds",
    )


class RaterOut(BaseModel):
    id: int
    name: str
    session_id: int
    token: str | None = Field(
        description="the bearer token, shown only now; None when it was set as a cookie"
    )


class Me(BaseModel):
    id: int
    name: str
    session_id: int


class LoginOut(BaseModel):
    caller: Literal["admin", "rater"]
    rater: Me | None = Field(description="the rater, when the token is a rater's")


class TrialBrief(BaseModel):
    id: int
    index_in_session: int
    batch_index: int
    state: TrialState
    replay_url: str | None
    force_url: str | None


class UpcomingOut(BaseModel):
    """The item expected after this one (not held for the rater): for prefetching."""

    kind: Literal["rate", "compare"]
    trial_id: int
    other_trial_id: int | None
    replay_url: str
    view_url: str


class CameraOut(BaseModel):
    """A camera for viser's client URL (world frame, m; vertical field of view)."""

    position: list[float]
    look_at: list[float]
    up: list[float]
    fov_rad: float
    fov_deg: float


class ReplayTrialOut(BaseModel):
    start_s: float = Field(description="the trial time at the recording's time 0 (s)")
    offset_world: list[float] = Field(description="the trial's shift in the scene (m)")
    events_s: dict[str, float | None] = Field(
        description="reach_start, first_contact, release, drop, gave_up in recording time"
    )


class ReplayViewOut(BaseModel):
    """How the page shows a replay (sim.replay.replay_view): its length, each trial's
    events on the recording's clock, how far it must play to count as watched, the camera
    framing the handover at the page's aspect (width / height)."""

    duration_s: float
    aspect: float
    trials: list[ReplayTrialOut]
    watch_until_s: float
    camera: CameraOut


class NextRate(BaseModel):
    kind: Literal["rate"] = "rate"
    trial: TrialBrief
    progress: ProgressOut
    upcoming: UpcomingOut | None = None
    view_url: str
    watch_gate: bool = Field(description="answers wait until the replay was watched")
    watch_s: float | None = Field(
        description=(
            "seconds the replay takes to play at normal speed through release + 0.3 s; with "
            "the watch gate on, an answer sooner than this after serving is refused (409)"
        )
    )


class NextCompare(BaseModel):
    kind: Literal["compare"] = "compare"
    trial_a: TrialBrief
    trial_b: TrialBrief
    replay_url: str
    progress: ProgressOut
    upcoming: UpcomingOut | None = None
    view_url: str
    watch_gate: bool = Field(description="answers wait until the replay was watched")
    watch_s: float | None = Field(
        description=("seconds the pair's replay takes to play through both releases + 0.3 s")
    )


class NextWait(BaseModel):
    kind: Literal["wait"] = "wait"
    reason: WaitReason
    message: str
    retry_after_s: float
    progress: ProgressOut | None


# What /next answers: the client tells the three apart by `kind` (a discriminator in the
# schema, so generated clients get a tagged union).
NextOut = Annotated[NextRate | NextCompare | NextWait, Field(discriminator="kind")]


class FeedbackOut(BaseModel):
    kind: AnswerKind
    id: int
    created: bool = Field(description="False when a retry returned the stored answer")
    trial_id: int | None = None
    other_trial_id: int | None = None
    score: int | None = None
    choice: Choice | None = None
    submitted_at: dt.datetime | None = None
    replay_url: str | None = Field(
        default=None, description="a comparison's signed pair replay (undo)"
    )


class ParamOut(BaseModel):
    name: str
    unit: str
    value: float


class FeedbackRow(BaseModel):
    kind: Literal["score", "preference"]
    id: int
    rater_id: int
    rater_name: str
    score: int | None = None
    choice: Choice | None = None
    trial_a: int | None = None
    trial_b: int | None = None
    created_at: dt.datetime
    withdrawn_at: dt.datetime | None
    repeat_of: int | None = Field(
        default=None,
        description="the answer this blinded repeat asks again (app.services.repeats); shown "
        "to the admin only, so that a rater never learns which of its items were repeats",
    )


class TrialOut(BaseModel):
    id: int
    session_id: int
    index_in_session: int
    batch_index: int
    policy_version: int
    state: TrialState
    seed: int
    context_true_m_per_s: float
    context_estimated_m_per_s: float | None
    params: list[ParamOut] | None
    metrics: dict[str, Any] | None
    error: str | None
    attempts: int
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    replay_url: str | None
    force_url: str | None
    latent_reward_mean: float | None
    latent_reward_std: float | None
    feedback: list[FeedbackRow]


class ForceOut(BaseModel):
    time_s: list[float]
    human_force_n: list[float]
    first_contact_s: float | None
    release_s: float | None
    replay_start_s: float


class CurvePoint(BaseModel):
    policy_version: int
    batch_index: int
    n_trials: int
    latent_reward_mean: float | None
    latent_reward_std: float | None
    success_rate: float | None
    n_scores: int
    n_preferences: int = Field(
        description="live preferences asked for the batch's trials (their B is one of them), "
        "each counted once (app.services.answer_counts)"
    )


class PolicyOut(BaseModel):
    version: int
    created_at: dt.datetime
    reward_fit_id: int | None
    mean_offset: list[float]
    gains: list[list[float]]
    covariance: list[list[float]]
    update_report: dict[str, Any] | None
    param_names: list[str]
    static_m_per_s: float  # the approach speeds the two means are at
    dynamic_m_per_s: float
    mean_at_static: list[float]
    mean_at_dynamic: list[float]


class RefitOut(BaseModel):
    started: bool
    message: str


class SyntheticRaterIn(Strict):
    max_answers: int = Field(
        default=500, ge=1, le=10_000, description="stop after this many answers"
    )
    seed: StrictInt = Field(default=0, ge=0, le=2**31 - 1)


class SyntheticRaterOut(BaseModel):
    rater_id: int
    answers: int
    scores: int
    preferences: int
    skips: int
    reason: str = Field(description="why it stopped: the wait reason, or max_answers")


class ImportOut(BaseModel):
    session_id: int
    n_trials: int
    n_feedback: int
