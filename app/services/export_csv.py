"""The CSV export of a session: a zip of 5 tables (trials, feedback, raters, policies, fits)
built from the JSON export, with one trials.csv column per parameter and metric, the latent
rewards of the newest fit, and text cells a spreadsheet would run as formulas escaped."""

from __future__ import annotations

import csv
import io
import json
import zipfile
from typing import Any

from app.services.export_format import FIT_FIELDS, POLICY_FIELDS, TRIAL_FIELDS
from sim.params import PARAM_NAMES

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
    columns = list(dict.fromkeys(k for row in rows for k in row)) or list(TRIAL_FIELDS)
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
        "repeat_of_id",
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
        zf.writestr("policies.csv", _csv(data["policy_versions"], list(POLICY_FIELDS)))
        zf.writestr("fits.csv", _csv(data["reward_fits"], list(FIT_FIELDS)))
    return buffer.getvalue()
