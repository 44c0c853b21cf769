"""The database tables (SQLAlchemy 2 declarative). No business logic lives here.

The constraints that keep feedback honest are in the database itself, not only in code:
one live score per rater per trial, one live preference per rater per ordered pair (each
besides at most one live blinded repeat of it, ``repeat_of_id``), a client-made submission
id unique per rater. A row is never deleted: undoing or replacing
an answer sets its ``withdrawn_at`` (and ``replaced_by_id``) and adds a new row.

Alembic (``migrations/``) is the schema's authority; ``tests/migrations`` checks that these
models and the migrations agree. Timestamps are timezone-aware UTC
(:class:`app.db.types.UTCDateTime`). JSON columns hold plain lists and dicts; their shapes
are given per column, with d the number of controller parameters (7) and c the context
dimension.
"""

from __future__ import annotations

import datetime as dt
from typing import Any, ClassVar, Literal, get_args

from sqlalchemy import (
    JSON,
    CheckConstraint,
    ColumnElement,
    Float,
    ForeignKey,
    Index,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    and_,
    false,
    func,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from app.db.types import UTCDateTime, utc_now
from app.learning.choices import PREFERENCE_CHOICES, PreferenceChoice

# Each set of values once: the check constraints below take the tuples, the API's response
# models the Literals (app/api/schemas.py).
SessionState = Literal["active", "paused", "finished"]
TrialState = Literal["queued", "running", "done", "failed"]
AnswerKind = Literal["score", "preference", "skip"]
SESSION_STATES: tuple[str, ...] = get_args(SessionState)
TRIAL_STATES: tuple[str, ...] = get_args(TrialState)
FIT_TRIGGERS = ("batch", "admin")
SUBMISSION_KINDS = (*get_args(AnswerKind), "undo")
UNDO_TARGET_KINDS: tuple[str, ...] = get_args(AnswerKind)
SCORE_MIN, SCORE_MAX = 1, 10
# A rater's live answer to an item (at most one), and a live blinded repeat of one (at
# most one per answer): the conditions of the partial unique indexes below.
LIVE_ANSWER = "withdrawn_at IS NULL AND repeat_of_id IS NULL"
LIVE_REPEAT = "withdrawn_at IS NULL AND repeat_of_id IS NOT NULL"

# Named constraints, so that Alembic's batch mode on SQLite can find them again.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def one_of(column: str, values: tuple[str, ...]) -> str:
    """SQL for a CHECK that ``column`` holds one of ``values``."""
    listed = ", ".join(f"'{value}'" for value in values)
    return f"{column} IN ({listed})"


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map: ClassVar[dict[Any, Any]] = {
        dt.datetime: UTCDateTime(),
        # None is SQL NULL (not the JSON text 'null'), so NOT NULL and IS NULL mean what
        # they say on JSON columns too.
        dict[str, Any]: JSON(none_as_null=True),
        list[Any]: JSON(none_as_null=True),
    }


def created_at_column() -> Mapped[dt.datetime]:
    return mapped_column(UTCDateTime(), default=utc_now, server_default=func.now())


class LearningSession(Base):
    """One study: its configuration, join code and whether it is running."""

    __tablename__ = "sessions"
    __table_args__ = (CheckConstraint(one_of("state", SESSION_STATES), name="state"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    config: Mapped[dict[str, Any]]
    """The session's configuration; validated by the service layer, stored as given."""
    join_code: Mapped[str] = mapped_column(String(64), unique=True)
    state: Mapped[str] = mapped_column(String(16), default="active", server_default="active")
    created_at: Mapped[dt.datetime] = created_at_column()


class RewardFit(Base):
    """One fit of the latent-reward GP: what it found, from which feedback, how long it took."""

    __tablename__ = "reward_fits"
    __table_args__ = (CheckConstraint(one_of("trigger", FIT_TRIGGERS), name="trigger"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    hyperparameters: Mapped[dict[str, Any]]
    log_evidence: Mapped[float | None] = mapped_column(Float)
    feedback_rows: Mapped[dict[str, Any]]
    """Ids of the rows used: ``{"scores": [score ids], "preferences": [preference ids]}``."""
    n_trials: Mapped[int]
    seconds: Mapped[float] = mapped_column(Float)
    trigger: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[dt.datetime] = created_at_column()


class PolicyVersion(Base):
    """Policy π_k(ω|s) = N(a + K s, Σ): version 0 is the initial policy, then one per update."""

    __tablename__ = "policy_versions"
    __table_args__ = (UniqueConstraint("session_id", "version"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"))
    version: Mapped[int]
    mean_offset: Mapped[list[Any]]
    """a, shape (d,)."""
    gains: Mapped[list[Any]]
    """K, shape (d, c)."""
    covariance: Mapped[list[Any]]
    """Σ, shape (d, d)."""
    reward_fit_id: Mapped[int | None] = mapped_column(ForeignKey("reward_fits.id"))
    """The fit the update used; null for the initial policy."""
    update_report: Mapped[dict[str, Any] | None]
    """The C-REPS update: ``{"kl", "ess", "success", "reason"}``; null for the initial policy."""
    created_at: Mapped[dt.datetime] = created_at_column()

    reward_fit: Mapped[RewardFit | None] = relationship()


class Trial(Base):
    """One simulated handover: a job while queued or running, a result when done or failed."""

    __tablename__ = "trials"
    __table_args__ = (
        UniqueConstraint("session_id", "index_in_session"),
        CheckConstraint(one_of("state", TRIAL_STATES), name="state"),
        Index(None, "session_id", "state"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"))
    policy_version_id: Mapped[int] = mapped_column(ForeignKey("policy_versions.id"), index=True)
    batch_index: Mapped[int]
    index_in_session: Mapped[int]
    state: Mapped[TrialState] = mapped_column(String(16), default="queued", server_default="queued")
    seed: Mapped[int]
    context_true_m_per_s: Mapped[float] = mapped_column(Float)
    context_estimated_m_per_s: Mapped[float | None] = mapped_column(Float)
    policy_noise: Mapped[list[Any]]
    """The standard normals that drew ω from the policy, shape (d,)."""
    params: Mapped[list[Any] | None]
    """ω as run, shape (d,); null until the trial has run."""
    metrics: Mapped[dict[str, Any] | None]
    trajectory_path: Mapped[str | None] = mapped_column(String(500))
    replay_path: Mapped[str | None] = mapped_column(String(500))
    error: Mapped[str | None] = mapped_column(Text)
    attempts: Mapped[int] = mapped_column(default=0, server_default=text("0"))
    created_at: Mapped[dt.datetime] = created_at_column()
    started_at: Mapped[dt.datetime | None]
    finished_at: Mapped[dt.datetime | None]
    # The claim on a running trial (app.services.leases): the server process that runs it,
    # and when the claim lapses unless that process renews it.
    lease_owner: Mapped[str | None] = mapped_column(String(200))
    lease_expires_at: Mapped[dt.datetime | None]

    policy_version: Mapped[PolicyVersion] = relationship()


class Rater(Base):
    """A person (or a synthetic rater) taking part in one session."""

    __tablename__ = "raters"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    token_hash: Mapped[str] = mapped_column(String(128), unique=True)
    is_synthetic: Mapped[bool] = mapped_column(default=False, server_default=false())
    created_at: Mapped[dt.datetime] = created_at_column()


class Submission(Base):
    """Every answer a rater sends, keyed by the client's own id so a retry stores nothing new.

    The client id is unique per rater across all kinds; the row of the kind (score,
    preference, skip, undo) points back here through its unique ``submission_id``.
    """

    __tablename__ = "submissions"
    __table_args__ = (
        UniqueConstraint("rater_id", "client_id"),
        CheckConstraint(one_of("kind", SUBMISSION_KINDS), name="kind"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    rater_id: Mapped[int] = mapped_column(ForeignKey("raters.id"))
    client_id: Mapped[str] = mapped_column(String(100))
    kind: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[dt.datetime] = created_at_column()
    served_to_answer_s: Mapped[float | None] = mapped_column(Float)
    """Seconds from the item's first serving to this rater (`/next`) to the answer's
    arrival; null when the item was not served to the rater (e.g. a scripted answer)."""
    watch_s: Mapped[float | None] = mapped_column(Float)
    """Seconds the item's replay takes to play at normal speed through release + 0.3 s
    (app.services.watching); null for skips, undos and answers from before it was kept."""


class Score(Base):
    """A 1-10 score (the only non-SI number in the data) of one trial by one rater."""

    __tablename__ = "scores"
    __table_args__ = (
        CheckConstraint(f"score BETWEEN {SCORE_MIN} AND {SCORE_MAX}", name="score_range"),
        Index(
            "uq_scores_live_rater_id_trial_id",
            "rater_id",
            "trial_id",
            unique=True,
            sqlite_where=text(LIVE_ANSWER),
            postgresql_where=text(LIVE_ANSWER),
        ),
        Index(
            "uq_scores_live_repeat_of_id",
            "repeat_of_id",
            unique=True,
            sqlite_where=text(LIVE_REPEAT),
            postgresql_where=text(LIVE_REPEAT),
        ),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("submissions.id"), unique=True)
    rater_id: Mapped[int] = mapped_column(ForeignKey("raters.id"))
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id"), index=True)
    score: Mapped[int]
    created_at: Mapped[dt.datetime] = created_at_column()
    withdrawn_at: Mapped[dt.datetime | None]
    """When the score was undone or replaced; a withdrawn score is kept, never deleted."""
    replaced_by_id: Mapped[int | None] = mapped_column(ForeignKey("scores.id"))
    repeat_of_id: Mapped[int | None] = mapped_column(ForeignKey("scores.id"))
    """The score this one repeats: the same rater asked again, blinded, about the same
    trial (app.services.repeats). A repeat measures the rater's consistency and never
    counts as feedback a second time; null for an ordinary score."""


class Preference(Base):
    """A rater's answer to "which handover was better", A (left) or B (right) as shown."""

    __tablename__ = "preferences"
    __table_args__ = (
        CheckConstraint(one_of("choice", PREFERENCE_CHOICES), name="choice"),
        CheckConstraint("trial_a_id <> trial_b_id", name="two_trials"),
        Index(
            "uq_preferences_live_rater_id_trial_a_id_trial_b_id",
            "rater_id",
            "trial_a_id",
            "trial_b_id",
            unique=True,
            sqlite_where=text(LIVE_ANSWER),
            postgresql_where=text(LIVE_ANSWER),
        ),
        Index(
            "uq_preferences_live_repeat_of_id",
            "repeat_of_id",
            unique=True,
            sqlite_where=text(LIVE_REPEAT),
            postgresql_where=text(LIVE_REPEAT),
        ),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("submissions.id"), unique=True)
    rater_id: Mapped[int] = mapped_column(ForeignKey("raters.id"))
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    trial_a_id: Mapped[int] = mapped_column(ForeignKey("trials.id"), index=True)
    trial_b_id: Mapped[int] = mapped_column(ForeignKey("trials.id"), index=True)
    choice: Mapped[PreferenceChoice] = mapped_column(String(16))
    created_at: Mapped[dt.datetime] = created_at_column()
    withdrawn_at: Mapped[dt.datetime | None]
    replaced_by_id: Mapped[int | None] = mapped_column(ForeignKey("preferences.id"))
    repeat_of_id: Mapped[int | None] = mapped_column(ForeignKey("preferences.id"))
    """The preference this one repeats (as for scores); null for an ordinary one."""


class Skip(Base):
    """A rater passed on a trial (or, with ``other_trial_id``, on a comparison)."""

    __tablename__ = "skips"

    id: Mapped[int] = mapped_column(primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("submissions.id"), unique=True)
    rater_id: Mapped[int] = mapped_column(ForeignKey("raters.id"), index=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id"))
    other_trial_id: Mapped[int | None] = mapped_column(ForeignKey("trials.id"))
    created_at: Mapped[dt.datetime] = created_at_column()
    withdrawn_at: Mapped[dt.datetime | None]


class Undo(Base):
    """A rater took back an answer; the target row gets ``withdrawn_at``, nothing is deleted."""

    __tablename__ = "undos"
    __table_args__ = (
        CheckConstraint(one_of("target_kind", UNDO_TARGET_KINDS), name="target_kind"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("submissions.id"), unique=True)
    rater_id: Mapped[int] = mapped_column(ForeignKey("raters.id"), index=True)
    target_kind: Mapped[str] = mapped_column(String(16))
    target_id: Mapped[int]
    """Id of the row in ``scores``, ``preferences`` or ``skips``, as ``target_kind`` says."""
    created_at: Mapped[dt.datetime] = created_at_column()


class LatentReward(Base):
    """The GP's posterior latent reward of one trial under one fit."""

    __tablename__ = "latent_rewards"

    reward_fit_id: Mapped[int] = mapped_column(ForeignKey("reward_fits.id"), primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id"), primary_key=True, index=True)
    mean: Mapped[float] = mapped_column(Float)
    std: Mapped[float] = mapped_column(Float)


class AdminCredential(Base):
    """A hashed admin token (generated at first start when no token is configured)."""

    __tablename__ = "admin_credentials"

    id: Mapped[int] = mapped_column(primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(128), unique=True)
    created_at: Mapped[dt.datetime] = created_at_column()


def live_answer(table: type[Score] | type[Preference]) -> ColumnElement[bool]:
    """The rows of `table` that are feedback: live, and not a blinded repeat of another
    row (`LIVE_ANSWER`, the condition of the table's one-live-answer index). Every count
    of feedback and every fit reads answers through this, so a repeat never counts twice."""
    return and_(table.withdrawn_at.is_(None), table.repeat_of_id.is_(None))


def live_repeat(table: type[Score] | type[Preference]) -> ColumnElement[bool]:
    """The rows of `table` that are live blinded repeats (`LIVE_REPEAT`)."""
    return and_(table.withdrawn_at.is_(None), table.repeat_of_id.is_not(None))
