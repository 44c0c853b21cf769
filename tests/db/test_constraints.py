"""Every rule of the schema is kept by the database itself: rows that break one are refused
with an IntegrityError even when written with raw SQL, bypassing the application."""

from __future__ import annotations

import datetime as dt
from typing import Any

import pytest
import sqlalchemy as sa
from sqlalchemy import Engine
from sqlalchemy.exc import IntegrityError

from app.db import models

NOW = dt.datetime(2026, 12, 12, 10, 0, tzinfo=dt.UTC)


def insert(engine: Engine, model: type[models.Base], **values: Any) -> int:
    """Insert one row through a Core connection (no ORM session, no Python-side checks)
    in its own transaction; its primary key (the first column of it)."""
    with engine.begin() as connection:
        key = connection.execute(sa.insert(model).values(**values)).inserted_primary_key
        assert key is not None
        return int(key[0])


def refused(engine: Engine, model: type[models.Base], because: str, **values: Any) -> bool:
    """Whether the database refuses the row for the reason named (SQLite's message text);
    a refusal for any other reason fails the test, so a test cannot pass by accident."""
    try:
        insert(engine, model, **values)
    except IntegrityError as error:
        message = str(error.orig)
        assert because in message, f"refused, but for another reason: {message}"
        return True
    return False


class World:
    """One session with its initial policy, two done trials and two raters."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self.session_id = insert(
            engine, models.LearningSession, name="study", config={}, join_code="join-1"
        )
        self.policy_id = insert(
            engine,
            models.PolicyVersion,
            session_id=self.session_id,
            version=0,
            mean_offset=[0.0],
            gains=[[0.0]],
            covariance=[[1.0]],
        )
        self.trial_ids = [self.trial(index) for index in range(2)]
        self.rater_ids = [
            insert(
                engine,
                models.Rater,
                session_id=self.session_id,
                name=name,
                token_hash=f"hash-{name}",
            )
            for name in ("ann", "bob")
        ]
        self._client_ids = 0

    def trial(self, index: int, **values: Any) -> int:
        row = dict(
            session_id=self.session_id,
            policy_version_id=self.policy_id,
            batch_index=0,
            index_in_session=index,
            state="done",
            seed=index,
            context_true_m_per_s=0.2,
            policy_noise=[0.0],
        )
        return insert(self.engine, models.Trial, **(row | values))

    def submission(self, rater_id: int, kind: str = "score") -> int:
        self._client_ids += 1
        return insert(
            self.engine,
            models.Submission,
            rater_id=rater_id,
            client_id=f"client-{self._client_ids}",
            kind=kind,
        )

    def score_row(self, rater_id: int, trial_id: int, score: int = 5, **values: Any) -> dict:
        return dict(
            submission_id=self.submission(rater_id),
            rater_id=rater_id,
            trial_id=trial_id,
            score=score,
            **values,
        )

    def preference_row(
        self, rater_id: int, trial_a_id: int, trial_b_id: int, choice: str = "a", **values: Any
    ) -> dict:
        return dict(
            submission_id=self.submission(rater_id, "preference"),
            rater_id=rater_id,
            session_id=self.session_id,
            trial_a_id=trial_a_id,
            trial_b_id=trial_b_id,
            choice=choice,
            **values,
        )


@pytest.fixture
def world(engine: Engine) -> World:
    return World(engine)


def test_one_live_score_per_rater_per_trial(world: World) -> None:
    ann, bob = world.rater_ids
    trial = world.trial_ids[0]
    first = insert(world.engine, models.Score, **world.score_row(ann, trial, 4))
    assert refused(
        world.engine,
        models.Score,
        "UNIQUE constraint failed: scores.rater_id, scores.trial_id",
        **world.score_row(ann, trial, 6),
    )
    # A withdrawn score may sit beside the live one; another rater has their own.
    insert(world.engine, models.Score, **world.score_row(ann, trial, 6, withdrawn_at=NOW))
    insert(world.engine, models.Score, **world.score_row(bob, trial, 6))
    # Replacing: withdraw the live score, then the new one is the only live one.
    with world.engine.begin() as connection:
        connection.execute(
            sa.update(models.Score).where(models.Score.id == first).values(withdrawn_at=NOW)
        )
    replacement = insert(world.engine, models.Score, **world.score_row(ann, trial, 7))
    with world.engine.begin() as connection:
        connection.execute(
            sa.update(models.Score)
            .where(models.Score.id == first)
            .values(replaced_by_id=replacement)
        )


@pytest.mark.parametrize(("score", "accepted"), [(0, False), (1, True), (10, True), (11, False)])
def test_scores_are_between_1_and_10(world: World, score: int, accepted: bool) -> None:
    row = world.score_row(world.rater_ids[0], world.trial_ids[0], score)
    was_refused = refused(
        world.engine, models.Score, "CHECK constraint failed: ck_scores_score_range", **row
    )
    assert was_refused is not accepted


def test_client_id_is_unique_per_rater_across_kinds(world: World) -> None:
    ann, bob = world.rater_ids
    insert(world.engine, models.Submission, rater_id=ann, client_id="same", kind="score")
    assert refused(
        world.engine,
        models.Submission,
        "UNIQUE constraint failed: submissions.rater_id, submissions.client_id",
        rater_id=ann,
        client_id="same",
        kind="skip",
    )
    insert(world.engine, models.Submission, rater_id=bob, client_id="same", kind="score")


def test_a_submission_is_used_by_one_answer_only(world: World) -> None:
    row = world.score_row(world.rater_ids[0], world.trial_ids[0])
    insert(world.engine, models.Score, **row)
    other_trial = world.trial_ids[1]
    assert refused(
        world.engine,
        models.Score,
        "UNIQUE constraint failed: scores.submission_id",
        **(row | {"trial_id": other_trial}),
    )


def test_a_trial_is_not_compared_with_itself(world: World) -> None:
    trial = world.trial_ids[0]
    assert refused(
        world.engine,
        models.Preference,
        "CHECK constraint failed: ck_preferences_two_trials",
        **world.preference_row(world.rater_ids[0], trial, trial),
    )


def test_one_live_preference_per_rater_per_ordered_pair(world: World) -> None:
    ann, bob = world.rater_ids
    a, b = world.trial_ids
    insert(world.engine, models.Preference, **world.preference_row(ann, a, b, "a"))
    assert refused(
        world.engine,
        models.Preference,
        "UNIQUE constraint failed: preferences.rater_id, preferences.trial_a_id, "
        "preferences.trial_b_id",
        **world.preference_row(ann, a, b, "b"),
    )
    insert(
        world.engine, models.Preference, **world.preference_row(ann, a, b, "b", withdrawn_at=NOW)
    )
    insert(world.engine, models.Preference, **world.preference_row(ann, b, a, "equal"))
    insert(world.engine, models.Preference, **world.preference_row(bob, a, b, "cant_tell"))


def test_preference_choice_is_one_of_the_four(world: World) -> None:
    a, b = world.trial_ids
    assert refused(
        world.engine,
        models.Preference,
        "CHECK constraint failed: ck_preferences_choice",
        **world.preference_row(world.rater_ids[0], a, b, "A"),
    )


@pytest.mark.parametrize(
    ("model", "column", "bad", "good"),
    [
        (models.LearningSession, "state", "running", "paused"),
        (models.Trial, "state", "paused", "failed"),
        (models.Submission, "kind", "edit", "undo"),
        (models.RewardFit, "trigger", "cron", "admin"),
        (models.Undo, "target_kind", "undo", "skip"),
    ],
)
def test_kinds_and_states_are_checked(
    world: World, model: type[models.Base], column: str, bad: str, good: str
) -> None:
    ann = world.rater_ids[0]
    valid_rows: dict[type[models.Base], Any] = {
        models.LearningSession: lambda: dict(name="s", config={}, join_code=f"code-{column}"),
        models.Trial: lambda: dict(
            session_id=world.session_id,
            policy_version_id=world.policy_id,
            batch_index=0,
            index_in_session=100,
            seed=0,
            context_true_m_per_s=1.0,
            policy_noise=[0.0],
        ),
        models.Submission: lambda: dict(rater_id=ann, client_id="kinds"),
        models.RewardFit: lambda: dict(
            session_id=world.session_id,
            hyperparameters={},
            feedback_rows={},
            n_trials=0,
            seconds=0.1,
        ),
        models.Undo: lambda: dict(
            submission_id=world.submission(ann, "undo"), rater_id=ann, target_id=1
        ),
    }
    assert refused(
        world.engine, model, "CHECK constraint failed", **valid_rows[model](), **{column: bad}
    )
    insert(world.engine, model, **valid_rows[model](), **{column: good})


def test_defaults_are_in_the_database(world: World) -> None:
    with world.engine.begin() as connection:
        session_id = connection.execute(
            sa.text(
                "INSERT INTO sessions (name, config, join_code) VALUES ('raw', '{}', 'raw-code')"
                " RETURNING id"
            )
        ).scalar_one()
        trial_id = connection.execute(
            sa.text(
                "INSERT INTO trials (session_id, policy_version_id, batch_index,"
                " index_in_session, seed, context_true_m_per_s, policy_noise)"
                " VALUES (:session, :policy, 0, 0, 1, 0.5, '[0.0]') RETURNING id"
            ),
            {"session": session_id, "policy": world.policy_id},
        ).scalar_one()
        rater_id = connection.execute(
            sa.text(
                "INSERT INTO raters (session_id, name, token_hash)"
                " VALUES (:session, 'raw', 'raw-hash') RETURNING id"
            ),
            {"session": session_id},
        ).scalar_one()
    with world.engine.connect() as connection:
        session = connection.execute(
            sa.text("SELECT state, created_at FROM sessions WHERE id = :id"), {"id": session_id}
        ).one()
        trial = connection.execute(
            sa.text("SELECT state, attempts FROM trials WHERE id = :id"), {"id": trial_id}
        ).one()
        is_synthetic = connection.execute(
            sa.text("SELECT is_synthetic FROM raters WHERE id = :id"), {"id": rater_id}
        ).scalar_one()
    assert session.state == "active"
    assert session.created_at is not None
    assert (trial.state, trial.attempts) == ("queued", 0)
    assert is_synthetic == 0


@pytest.mark.parametrize(
    ("model", "column"),
    [
        (models.Score, "trial_id"),
        (models.Score, "rater_id"),
        (models.Score, "submission_id"),
        (models.Score, "replaced_by_id"),
        (models.Preference, "trial_b_id"),
        (models.Preference, "replaced_by_id"),
    ],
)
def test_foreign_keys_are_enforced(world: World, model: type[models.Base], column: str) -> None:
    a, b = world.trial_ids
    ann = world.rater_ids[0]
    row = world.score_row(ann, a) if model is models.Score else world.preference_row(ann, a, b)
    assert refused(world.engine, model, "FOREIGN KEY constraint failed", **(row | {column: 9999}))
    insert(world.engine, model, **row)


def test_a_trial_needs_an_existing_policy_version(world: World) -> None:
    with pytest.raises(IntegrityError, match="FOREIGN KEY constraint failed"):
        world.trial(50, policy_version_id=9999)


@pytest.mark.parametrize(
    ("model", "row"),
    [
        (models.LearningSession, {"name": "other", "config": {}, "join_code": "join-1"}),
        (models.AdminCredential, {"token_hash": "admin-hash"}),
        (models.Rater, {"name": "carl", "token_hash": "hash-ann"}),
    ],
)
def test_codes_and_token_hashes_are_unique(
    world: World, model: type[models.Base], row: dict[str, Any]
) -> None:
    insert(world.engine, models.AdminCredential, token_hash="admin-hash")
    if model is models.Rater:
        row = row | {"session_id": world.session_id}
    assert refused(world.engine, model, f"UNIQUE constraint failed: {model.__tablename__}.", **row)


def test_policy_versions_and_trial_indices_are_unique_in_a_session(world: World) -> None:
    assert refused(
        world.engine,
        models.PolicyVersion,
        "UNIQUE constraint failed: policy_versions.session_id, policy_versions.version",
        session_id=world.session_id,
        version=0,
        mean_offset=[1.0],
        gains=[[0.0]],
        covariance=[[1.0]],
    )
    with pytest.raises(IntegrityError, match=r"trials\.session_id, trials\.index_in_session"):
        world.trial(0)  # index_in_session 0 exists already
    other_session = insert(
        world.engine, models.LearningSession, name="other", config={}, join_code="join-2"
    )
    insert(
        world.engine,
        models.PolicyVersion,
        session_id=other_session,
        version=0,
        mean_offset=[0.0],
        gains=[[0.0]],
        covariance=[[1.0]],
    )


def test_one_latent_reward_per_fit_and_trial(world: World) -> None:
    fit = insert(
        world.engine,
        models.RewardFit,
        session_id=world.session_id,
        hyperparameters={},
        feedback_rows={"scores": [], "preferences": []},
        n_trials=2,
        seconds=0.1,
        trigger="batch",
    )
    trial = world.trial_ids[0]
    insert(world.engine, models.LatentReward, reward_fit_id=fit, trial_id=trial, mean=0.1, std=1)
    assert refused(
        world.engine,
        models.LatentReward,
        "UNIQUE constraint failed: latent_rewards.reward_fit_id, latent_rewards.trial_id",
        reward_fit_id=fit,
        trial_id=trial,
        mean=0.2,
        std=1,
    )


def test_required_json_is_not_null_and_optional_json_none_is_sql_null(world: World) -> None:
    assert refused(
        world.engine,
        models.LearningSession,
        "NOT NULL constraint failed: sessions.config",
        name="s",
        config=None,
        join_code="x",
    )
    with world.engine.connect() as connection:
        params_is_sql_null = connection.execute(
            sa.text("SELECT params IS NULL FROM trials WHERE id = :id"),
            {"id": world.trial(60, params=None)},
        ).scalar_one()
    assert params_is_sql_null == 1
