"""Export a session (JSON: everything to reanalyse or re-import it; CSV: a zip of 5 tables)
and import a JSON export as a new session.

The JSON export has format `handover-lab-session/1` and holds every row of the session —
withdrawn feedback included, with rater ids, timestamps and client ids, and each
answer's timing and flags (`app.services.watching`: how long after serving it came, how
long its replay takes to watch, whether it could have been watched, and whether it came
within a second of the rater's previous answer) — the policy
versions, the reward fits with the ids of the feedback rows each used, and the latent
rewards per fit. Tokens and file paths are never exported. Import creates a new session
(new ids, a new join code, paused unless it was finished) and new raters without tokens,
and maps every reference to the new ids. It takes no file paths, even from an older export
that has them: the server re-simulates each done trial's trajectory and replay from its
seed and keeps them only if they reproduce the stored outcome (`app.services.restoring`),
so an import can never point a file route at a file the server did not write.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import zipfile
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from app.db import models
from app.services import tokens, watching
from app.services.session_config import SessionConfig
from app.services.text import checked_text
from sim.params import PARAM_NAMES

FORMAT = "handover-lab-session/1"

_TRIAL_FIELDS = (
    "id",
    "index_in_session",
    "batch_index",
    "policy_version_id",
    "state",
    "seed",
    "context_true_m_per_s",
    "context_estimated_m_per_s",
    "policy_noise",
    "params",
    "metrics",
    "error",
    "attempts",
    "created_at",
    "started_at",
    "finished_at",
)
_POLICY_FIELDS = (
    "id",
    "version",
    "mean_offset",
    "gains",
    "covariance",
    "reward_fit_id",
    "update_report",
    "created_at",
)
_FIT_FIELDS = (
    "id",
    "hyperparameters",
    "log_evidence",
    "feedback_rows",
    "n_trials",
    "seconds",
    "trigger",
    "created_at",
)


class ExportFormatError(ValueError):
    """An import file that cannot be read as a session export; the message says why."""


def _value(v: Any) -> Any:
    return v.isoformat() if isinstance(v, dt.datetime) else v


def _row(obj: Any, names: tuple[str, ...]) -> dict[str, Any]:
    return {n: _value(getattr(obj, n)) for n in names}


def export_session(db: Session, session: models.LearningSession) -> dict[str, Any]:
    """The whole session as one JSON-ready dict (see the module docstring)."""
    sid = session.id
    trials = db.scalars(
        select(models.Trial)
        .where(models.Trial.session_id == sid)
        .order_by(models.Trial.index_in_session)
    ).all()
    trial_ids = [t.id for t in trials]
    raters = db.scalars(
        select(models.Rater).where(models.Rater.session_id == sid).order_by(models.Rater.id)
    ).all()
    rater_ids = [r.id for r in raters]
    subs = {
        s.id: s
        for s in db.scalars(
            select(models.Submission).where(models.Submission.rater_id.in_(rater_ids))
        )
    }

    flags = watching.answer_flags(list(subs.values()))

    def sub(row: Any) -> dict[str, Any]:
        s = subs[row.submission_id]
        out = {"client_id": s.client_id, "submitted_at": _value(s.created_at)}
        if s.id in flags:
            f = flags[s.id]
            out |= {
                "served_to_answer_s": s.served_to_answer_s,
                "watch_s": s.watch_s,
                "could_have_watched": f.could_have_watched,
                "after_previous_answer_s": f.after_previous_s,
                "rapid": f.rapid,
            }
        return out

    scores = db.scalars(
        select(models.Score).where(models.Score.trial_id.in_(trial_ids)).order_by(models.Score.id)
    ).all()
    prefs = db.scalars(
        select(models.Preference)
        .where(models.Preference.session_id == sid)
        .order_by(models.Preference.id)
    ).all()
    skips = db.scalars(
        select(models.Skip).where(models.Skip.rater_id.in_(rater_ids)).order_by(models.Skip.id)
    ).all()
    undos = db.scalars(
        select(models.Undo).where(models.Undo.rater_id.in_(rater_ids)).order_by(models.Undo.id)
    ).all()
    fits = db.scalars(
        select(models.RewardFit)
        .where(models.RewardFit.session_id == sid)
        .order_by(models.RewardFit.id)
    ).all()
    latents = db.scalars(
        select(models.LatentReward).where(models.LatentReward.trial_id.in_(trial_ids))
    ).all()
    return {
        "format": FORMAT,
        "exported_at": dt.datetime.now(dt.UTC).isoformat(),
        "session": {
            "id": sid,
            "name": session.name,
            "state": session.state,
            "config": session.config,
            "created_at": _value(session.created_at),
        },
        "raters": [
            {
                "id": r.id,
                "name": r.name,
                "is_synthetic": r.is_synthetic,
                "created_at": _value(r.created_at),
            }
            for r in raters
        ],
        "policy_versions": [
            _row(p, _POLICY_FIELDS)
            for p in db.scalars(
                select(models.PolicyVersion)
                .where(models.PolicyVersion.session_id == sid)
                .order_by(models.PolicyVersion.version)
            )
        ],
        "trials": [_row(t, _TRIAL_FIELDS) for t in trials],
        "scores": [
            {
                "id": s.id,
                "rater_id": s.rater_id,
                "trial_id": s.trial_id,
                "score": s.score,
                "created_at": _value(s.created_at),
                "withdrawn_at": _value(s.withdrawn_at),
                "replaced_by_id": s.replaced_by_id,
                **sub(s),
            }
            for s in scores
        ],
        "preferences": [
            {
                "id": p.id,
                "rater_id": p.rater_id,
                "trial_a_id": p.trial_a_id,
                "trial_b_id": p.trial_b_id,
                "choice": p.choice,
                "created_at": _value(p.created_at),
                "withdrawn_at": _value(p.withdrawn_at),
                "replaced_by_id": p.replaced_by_id,
                **sub(p),
            }
            for p in prefs
        ],
        "skips": [
            {
                "id": k.id,
                "rater_id": k.rater_id,
                "trial_id": k.trial_id,
                "other_trial_id": k.other_trial_id,
                "created_at": _value(k.created_at),
                "withdrawn_at": _value(k.withdrawn_at),
                **sub(k),
            }
            for k in skips
        ],
        "undos": [
            {
                "id": u.id,
                "rater_id": u.rater_id,
                "target_kind": u.target_kind,
                "target_id": u.target_id,
                "created_at": _value(u.created_at),
                **sub(u),
            }
            for u in undos
        ],
        "reward_fits": [_row(f, _FIT_FIELDS) for f in fits],
        "latent_rewards": [
            {"reward_fit_id": r.reward_fit_id, "trial_id": r.trial_id, "mean": r.mean, "std": r.std}
            for r in latents
        ],
    }


# A cell a spreadsheet would run as a formula starts with one of these, after any spaces
# (OWASP, "CSV Injection"; the full-width forms too); such a TEXT cell is written with a
# leading apostrophe (numbers are written as numbers). A text value such as a client id
# "-12" therefore reads back as "'-12".
_FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r", "\uff1d", "\uff0b", "\uff0d", "\uff20")


def _cell(value: Any) -> Any:
    if isinstance(value, list | dict):
        value = json.dumps(value)
    if isinstance(value, str) and (
        value.startswith(_FORMULA_STARTS) or value.lstrip(" ").startswith(_FORMULA_STARTS)
    ):
        return "'" + value
    return value


def _csv(rows: list[dict[str, Any]], columns: list[str]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _cell(v) for k, v in row.items()})
    return buffer.getvalue()


def _trial_rows(data: dict[str, Any]) -> tuple[list[dict[str, Any]], list[str]]:
    """trials.csv: one column per controller parameter (its name carries its unit), per
    policy noise component and per metric (`metric_<name>`), and the latent reward of each
    trial from the session's newest fit."""
    fits = [f["id"] for f in data["reward_fits"]]
    newest = {
        r["trial_id"]: r for r in data["latent_rewards"] if fits and r["reward_fit_id"] == max(fits)
    }
    rows = []
    for t in data["trials"]:
        row = {k: v for k, v in t.items() if k not in ("params", "policy_noise", "metrics")}
        for name, values in (("", t["params"]), ("policy_noise_", t["policy_noise"])):
            for p, value in zip(PARAM_NAMES, values or [None] * len(PARAM_NAMES), strict=True):
                row[f"{name}{p}"] = value
        latent = newest.get(t["id"])
        row["latent_reward_mean"] = None if latent is None else latent["mean"]
        row["latent_reward_std"] = None if latent is None else latent["std"]
        for k, v in (t["metrics"] or {}).items():
            row[f"metric_{k}"] = v
        rows.append(row)
    columns = list(dict.fromkeys(k for row in rows for k in row)) or list(_TRIAL_FIELDS)
    return rows, columns


def export_csv_zip(data: dict[str, Any]) -> bytes:
    """trials.csv, feedback.csv, raters.csv, policies.csv and fits.csv in one zip, from
    `export_session`. Raters appear by id everywhere but raters.csv, which alone holds their
    names (share the others without it)."""
    trials, trial_columns = _trial_rows(data)
    feedback = (
        [{"kind": "score", **s} for s in data["scores"]]
        + [{"kind": "preference", **p} for p in data["preferences"]]
        + [{"kind": "skip", **k} for k in data["skips"]]
        + [{"kind": "undo", **u} for u in data["undos"]]
    )
    feedback.sort(key=lambda r: r["submitted_at"])
    feedback_columns = [
        "kind",
        "id",
        "rater_id",
        "client_id",
        "submitted_at",
        "trial_id",
        "score",
        "trial_a_id",
        "trial_b_id",
        "choice",
        "other_trial_id",
        "target_kind",
        "target_id",
        "withdrawn_at",
        "replaced_by_id",
        "served_to_answer_s",
        "watch_s",
        "could_have_watched",
        "after_previous_answer_s",
        "rapid",
    ]
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("trials.csv", _csv(trials, trial_columns))
        zf.writestr("feedback.csv", _csv(feedback, feedback_columns))
        zf.writestr(
            "raters.csv", _csv(data["raters"], ["id", "name", "is_synthetic", "created_at"])
        )
        zf.writestr("policies.csv", _csv(data["policy_versions"], list(_POLICY_FIELDS)))
        zf.writestr("fits.csv", _csv(data["reward_fits"], list(_FIT_FIELDS)))
    return buffer.getvalue()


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
        fit = models.RewardFit(
            session_id=session.id,
            hyperparameters=f["hyperparameters"],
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
                for k in _TRIAL_FIELDS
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
    n_feedback = 0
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

    for s in data["scores"]:
        sub = submission("score", s)
        score_row = models.Score(
            submission_id=sub.id,
            rater_id=sub.rater_id,
            trial_id=trials[s["trial_id"]],
            score=s["score"],
            created_at=_time(s["created_at"]),
            withdrawn_at=_time(s["withdrawn_at"]),
        )
        db.add(score_row)
        db.flush()
        new_ids[("score", s["id"])] = score_row.id
        n_feedback += 1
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
        )
        db.add(pref_row)
        db.flush()
        new_ids[("preference", p["id"])] = pref_row.id
        n_feedback += 1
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
        db.add(skip_row)
        db.flush()
        new_ids[("skip", k["id"])] = skip_row.id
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
    return session, len(trials), n_feedback
