"""Export and import routes."""

from __future__ import annotations

import json
from typing import Literal

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from app.api import schemas
from app.api.deps import (
    AdminDep,
    DbDep,
    OrchestratorDep,
    SettingsDep,
    WriterDep,
    get_session_or_404,
    session_bounds,
)
from app.api.responses import BINARY, BODY, BY_ID, ROLE, errors
from app.api.schemas import IdPath
from app.services import export, sessions

router = APIRouter(prefix="/api/sessions", tags=["export"])

_TABLES = (
    "raters",
    "policy_versions",
    "trials",
    "scores",
    "preferences",
    "skips",
    "undos",
    "reward_fits",
    "latent_rewards",
)
# A session's JSON export (app/services/export.py), what the import takes back: its rows
# are described there, not here (the schema says only what an import checks first).
SESSION_EXPORT_SCHEMA = {
    "title": "SessionExport",
    "type": "object",
    "required": ["format", "session", *_TABLES],
    "properties": {
        "format": {"const": export.FORMAT},
        "exported_at": {"type": "string"},
        "session": {"type": "object"},
        **{table: {"type": "array", "items": {"type": "object"}} for table in _TABLES},
    },
}


@router.get(
    "/{session_id}/export",
    responses={
        200: {
            "description": "format=json: the export; format=csv: a zip of its tables",
            "content": {
                "application/json": {"schema": SESSION_EXPORT_SCHEMA},
                "application/zip": {"schema": BINARY},
            },
        },
        **errors(*ROLE, *BY_ID),
    },
)
def export_session(
    session_id: IdPath, db: DbDep, _: AdminDep, format: Literal["json", "csv"] = "json"
) -> Response:
    """Admin: JSON, everything to reanalyse or re-import the session; CSV, a zip of its
    tables (app.services.export)."""
    session = get_session_or_404(db, session_id)
    data = export.export_session(db, session)
    stem = f"handover-session-{session_id}"
    if format == "json":
        return JSONResponse(
            data, headers={"Content-Disposition": f'attachment; filename="{stem}.json"'}
        )
    return Response(
        export.export_csv_zip(data),
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="{stem}.zip"'},
    )


@router.post(
    "/import",
    status_code=201,
    response_model=schemas.ImportOut,
    responses=errors(
        *ROLE,
        *BODY,
        409,
        why={
            409: "the server's bounds on open sessions or queued trials are reached",
            413: "an export larger than 256 MiB",
            422: "not JSON, not a session export, or an incomplete one",
        },
    ),
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": SESSION_EXPORT_SCHEMA}},
        }
    },
)
async def import_session(
    request: Request,
    writer: WriterDep,
    orchestrator: OrchestratorDep,
    settings: SettingsDep,
    _: AdminDep,
) -> schemas.ImportOut:
    """Admin: a JSON export becomes a new session (new ids; raters without tokens). Its done
    trials' files are re-simulated from their seeds in the background; file paths in the
    export are ignored."""
    try:
        data = json.loads(await request.body())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise HTTPException(422, f"body: not valid JSON ({exc})") from exc
    except RecursionError as exc:
        raise HTTPException(422, "body: nested too deeply to parse") from exc

    def store() -> tuple[int, int, int]:
        with writer() as db:
            simulations = export.simulations_to_queue(data)
            sessions.check_room(db, session_bounds(settings), new_trials=simulations)
            session, n_trials, n_feedback = export.import_session(db, data)
            return session.id, n_trials, n_feedback

    try:
        session_id, n_trials, n_feedback = await run_in_threadpool(store)
    except export.ExportFormatError as exc:
        raise HTTPException(422, str(exc)) from exc
    orchestrator.wake()
    return schemas.ImportOut(session_id=session_id, n_trials=n_trials, n_feedback=n_feedback)
