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
    WriterDep,
    get_session_or_404,
)
from app.api.schemas import IdPath
from app.services import export

router = APIRouter(prefix="/api/sessions", tags=["export"])


@router.get("/{session_id}/export")
def export_session(session_id: IdPath, db: DbDep, _: AdminDep,
                   format: Literal["json", "csv"] = "json") -> Response:
    """Admin: JSON, everything to reanalyse or re-import the session; CSV, a zip of its
    tables (app.services.export)."""
    session = get_session_or_404(db, session_id)
    data = export.export_session(db, session)
    stem = f"handover-session-{session_id}"
    if format == "json":
        return JSONResponse(data, headers={
            "Content-Disposition": f'attachment; filename="{stem}.json"'})
    return Response(export.export_csv_zip(data), media_type="application/zip", headers={
        "Content-Disposition": f'attachment; filename="{stem}.zip"'})


@router.post("/import", status_code=201, response_model=schemas.ImportOut)
async def import_session(request: Request, writer: WriterDep, orchestrator: OrchestratorDep,
                         _: AdminDep) -> schemas.ImportOut:
    """Admin: a JSON export becomes a new session (new ids; raters without tokens). Its done
    trials' files are re-simulated from their seeds in the background; file paths in the
    export are ignored."""
    try:
        data = json.loads(await request.body())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise HTTPException(422, f"body: not valid JSON ({exc})") from exc
    def store() -> tuple[int, int, int]:
        with writer() as db:
            session, n_trials, n_feedback = export.import_session(db, data)
            return session.id, n_trials, n_feedback

    try:
        session_id, n_trials, n_feedback = await run_in_threadpool(store)
    except export.ExportFormatError as exc:
        raise HTTPException(422, str(exc)) from exc
    orchestrator.wake()
    return schemas.ImportOut(session_id=session_id, n_trials=n_trials, n_feedback=n_feedback)
