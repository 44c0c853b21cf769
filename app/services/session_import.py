"""The import of a session's JSON export as a new session.

Import creates a new session (new ids, a new join code, paused unless it was finished) and
new raters without tokens, and maps every reference to the new ids. It takes no file paths,
even from an older export that has them: the server re-simulates each done trial's
trajectory and replay from its seed and keeps them only if they reproduce the stored outcome
(`app.services.restoring`), so an import can never point a file route at a file the server
did not write.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from app.db import models
from app.services import tokens
from app.services.export_format import FORMAT, TRIAL_FIELDS, ExportFormatError
from app.services.refits import NOISE_BY_RATER, SCORE_NOISE_BY_RATER
from app.services.session_config import SessionConfig
from app.services.text import checked_text


def simulations_to_queue(data: Any) -> int:
    """How many simulations an import would queue: its queued or running trials, which run
    again (unless the session is finished), and its done ones, whose files are re-simulated
    (app.services.restoring); 0 for what is not an export, which the import then refuses."""
    trials = data.get("trials") if isinstance(data, dict) else None
    if not isinstance(trials, list):
        return 0
    meta = data.get("session")
    finished = isinstance(meta, dict) and meta.get("state") == "finished"
    # A finished session is imported finished: its queued trials never run.
    states = ("done",) if finished else ("queued", "running", "done")
    return sum(1 for t in trials if isinstance(t, dict) and t.get("state") in states)


def _time(value: str | None) -> dt.datetime | None:
    return None if value is None else dt.datetime.fromisoformat(value)


def import_session(db: Session, data: Any) -> tuple[models.LearningSession, int, int]:
    """A JSON export as a new session. Returns (session, trials, feedback rows)."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ExportFormatError(f"not a session export: 'format' must be {FORMAT!r}")
    try:
        return _import(db, data)
    except (
        KeyError,
        TypeError,
        ValueError,
        AttributeError,
        OverflowError,
        DBAPIError,
    ) as exc:  # DBAPIError: a value the database refuses (range, unique)
        db.rollback()
        raise ExportFormatError(f"the export is incomplete or malformed: {exc!r}") from exc


def _import(db: Session, data: dict[str, Any]) -> tuple[models.LearningSession, int, int]:
    meta = data["session"]
    config = SessionConfig.model_validate(meta["config"])
    # Imported paused: its queued trials must not start simulating (and refitting) as a second
    # live copy of the study until the researcher resumes it on purpose.
    state = "finished" if meta["state"] == "finished" else "paused"
    session = models.LearningSession(
        name=checked_text(meta["name"], "the session's name", 200),
        config=config.model_dump(mode="json"),
        join_code=tokens.new_join_code(),
        state=state,
        created_at=_time(meta["created_at"]),
    )
    db.add(session)
    db.flush()
    raters: dict[int, int] = {}
    for r in data["raters"]:
        row = models.Rater(
            session_id=session.id,
            name=checked_text(r["name"], f"rater {r['id']}'s name", 100),
            token_hash=tokens.hash_token(tokens.new_token()),
            is_synthetic=bool(r["is_synthetic"]),
            created_at=_time(r["created_at"]),
        )
        db.add(row)
        db.flush()
        raters[r["id"]] = row.id
    fits: dict[int, int] = {}
    for f in data["reward_fits"]:
        hyperparameters = dict(f["hyperparameters"])
        for key in (NOISE_BY_RATER, SCORE_NOISE_BY_RATER):  # keyed by rater id: the new ids
            if hyperparameters.get(key):
                hyperparameters[key] = {
                    str(raters[int(old)]): k for old, k in hyperparameters[key].items()
                }
        fit = models.RewardFit(
            session_id=session.id,
            hyperparameters=hyperparameters,
            log_evidence=f["log_evidence"],
            feedback_rows={},
            n_trials=f["n_trials"],
            seconds=f["seconds"],
            trigger=f["trigger"],
            created_at=_time(f["created_at"]),
        )
        db.add(fit)
        db.flush()
        fits[f["id"]] = fit.id
    policies: dict[int, int] = {}
    for p in data["policy_versions"]:
        pv = models.PolicyVersion(
            session_id=session.id,
            version=p["version"],
            mean_offset=p["mean_offset"],
            gains=p["gains"],
            covariance=p["covariance"],
            reward_fit_id=fits.get(p["reward_fit_id"]),
            update_report=p["update_report"],
            created_at=_time(p["created_at"]),
        )
        db.add(pv)
        db.flush()
        policies[p["id"]] = pv.id
    trials: dict[int, int] = {}
    for t in data["trials"]:
        state = "queued" if t["state"] == "running" else t["state"]
        trial_row = models.Trial(
            session_id=session.id,
            policy_version_id=policies[t["policy_version_id"]],
            **{
                k: t[k]
                for k in TRIAL_FIELDS
                if k
                not in (
                    "id",
                    "policy_version_id",
                    "state",
                    "created_at",
                    "started_at",
                    "finished_at",
                )
            },
            state=state,
            created_at=_time(t["created_at"]),
            started_at=_time(t["started_at"]),
            finished_at=_time(t["finished_at"]),
        )
        db.add(trial_row)
        db.flush()
        trials[t["id"]] = trial_row.id
    new_ids: dict[tuple[str, int], int] = {}

    def submission(kind: str, row: dict[str, Any]) -> models.Submission:
        s = models.Submission(
            rater_id=raters[row["rater_id"]],
            client_id=checked_text(row["client_id"], f"{kind} client_id", 100),
            kind=kind,
            created_at=_time(row["submitted_at"]),
            served_to_answer_s=row.get("served_to_answer_s"),
            watch_s=row.get("watch_s"),
        )
        db.add(s)
        db.flush()
        return s

    def keep(kind: str, old_id: int, row: models.Score | models.Preference | models.Skip) -> None:
        """Insert one answer row and note its new id under its exported (kind, id)."""
        db.add(row)
        db.flush()
        new_ids[(kind, old_id)] = row.id

    def repeat_of(kind: str, row: dict[str, Any]) -> int | None:
        """The new id of the answer a blinded repeat repeats (exported before it: ids grow
        with time); None for an ordinary answer or an export from before repeats."""
        old = row.get("repeat_of_id")
        return None if old is None else new_ids[(kind, old)]

    for s in data["scores"]:
        sub = submission("score", s)
        score_row = models.Score(
            submission_id=sub.id,
            rater_id=sub.rater_id,
            trial_id=trials[s["trial_id"]],
            score=s["score"],
            created_at=_time(s["created_at"]),
            withdrawn_at=_time(s["withdrawn_at"]),
            repeat_of_id=repeat_of("score", s),
        )
        keep("score", s["id"], score_row)
    for p in data["preferences"]:
        sub = submission("preference", p)
        pref_row = models.Preference(
            submission_id=sub.id,
            rater_id=sub.rater_id,
            session_id=session.id,
            trial_a_id=trials[p["trial_a_id"]],
            trial_b_id=trials[p["trial_b_id"]],
            choice=p["choice"],
            created_at=_time(p["created_at"]),
            withdrawn_at=_time(p["withdrawn_at"]),
            repeat_of_id=repeat_of("preference", p),
        )
        keep("preference", p["id"], pref_row)
    for k in data["skips"]:
        sub = submission("skip", k)
        skip_row = models.Skip(
            submission_id=sub.id,
            rater_id=sub.rater_id,
            trial_id=trials[k["trial_id"]],
            other_trial_id=(None if k["other_trial_id"] is None else trials[k["other_trial_id"]]),
            created_at=_time(k["created_at"]),
            withdrawn_at=_time(k["withdrawn_at"]),
        )
        keep("skip", k["id"], skip_row)
    for u in data["undos"]:
        sub = submission("undo", u)
        db.add(
            models.Undo(
                submission_id=sub.id,
                rater_id=sub.rater_id,
                target_kind=u["target_kind"],
                target_id=new_ids[(u["target_kind"], u["target_id"])],
                created_at=_time(u["created_at"]),
            )
        )
    for s in data["scores"]:
        if s["replaced_by_id"] is not None:
            db.get_one(models.Score, new_ids[("score", s["id"])]).replaced_by_id = new_ids[
                ("score", s["replaced_by_id"])
            ]
    for p in data["preferences"]:
        if p["replaced_by_id"] is not None:
            db.get_one(
                models.Preference, new_ids[("preference", p["id"])]
            ).replaced_by_id = new_ids[("preference", p["replaced_by_id"])]
    for f in data["reward_fits"]:
        used = f["feedback_rows"] or {}
        db.get_one(models.RewardFit, fits[f["id"]]).feedback_rows = {
            "scores": [new_ids[("score", i)] for i in used.get("scores", [])],
            "preferences": [new_ids[("preference", i)] for i in used.get("preferences", [])],
        }
    for r in data["latent_rewards"]:
        db.add(
            models.LatentReward(
                reward_fit_id=fits[r["reward_fit_id"]],
                trial_id=trials[r["trial_id"]],
                mean=r["mean"],
                std=r["std"],
            )
        )
    db.commit()
    return session, len(trials), len(data["scores"]) + len(data["preferences"])
