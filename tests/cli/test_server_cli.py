"""`handover export` / `handover import` on a real SQLite file, and the admin token made at
first start (printed once, stored hashed)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.db import models
from app.db.engine import make_engine, make_sessionmaker, upgrade_to_head
from app.main import create_app
from app.services import feedback, sessions
from app.services.session_config import SessionConfig
from app.settings import Settings
from tests.factories import mark_done

HANDOVER = [sys.executable, "-m", "app.cli"]


def _run(url: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "HANDOVER_DATABASE_URL": url}
    return subprocess.run(
        [*HANDOVER, *args], capture_output=True, text=True, timeout=120, check=False, env=env
    )


def _session_with_answers(url: str) -> int:
    upgrade_to_head(url)
    engine = make_engine(url)
    with make_sessionmaker(engine)() as db:
        session = sessions.create_session(
            db, name="cli", config=SessionConfig(n_initial_trials=2, max_trials=2)
        )
        a, b = db.scalars(select(models.Trial.id).order_by(models.Trial.id)).all()
        mark_done(db, [a, b])
        rater, _ = sessions.add_rater(db, session=session, name="ann")
        feedback.record_score(db, rater=rater, trial_id=a, score=9, client_id="1")
        feedback.record_preference(
            db, rater=rater, trial_a=a, trial_b=b, choice="equal", client_id="2"
        )
        sid = session.id
    engine.dispose()
    return sid


def test_export_then_import_round_trips_a_session(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'h.db'}"
    sid = _session_with_answers(url)
    out = tmp_path / "s.json"
    proc = _run(url, "export", str(sid), "--format", "json", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["bytes"] == out.stat().st_size
    data = json.loads(out.read_text())
    assert [s["score"] for s in data["scores"]] == [9]
    assert [p["choice"] for p in data["preferences"]] == ["equal"]
    zipped = tmp_path / "s.zip"
    assert _run(url, "export", str(sid), "--format", "csv", "--out", str(zipped)).returncode == 0
    with zipfile.ZipFile(zipped) as zf:
        assert "equal" in zf.read("feedback.csv").decode()
    proc = _run(url, "import", str(out))
    assert proc.returncode == 0, proc.stderr
    imported = json.loads(proc.stdout)
    assert imported["session"] != sid and imported["feedback"] == 2
    # errors name what is wrong and store nothing
    assert "does not exist" in _run(url, "export", "999", "--out", str(out)).stderr
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something else"}')
    proc = _run(url, "import", str(bad))
    assert proc.returncode != 0 and "format" in proc.stderr


def test_a_generated_admin_token_is_printed_once_and_works(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    settings = Settings(
        database_url=f"sqlite:///{tmp_path / 'h.db'}", data_dir=tmp_path / "data", admin_token=None
    )
    with TestClient(create_app(settings, run_orchestrator=False)) as client:
        printed = capsys.readouterr().err
        token = printed.split("admin token (shown once, stored hashed): ")[1].split()[0]
        ok = client.post(
            "/api/sessions", json={"name": "x"}, headers={"Authorization": f"Bearer {token}"}
        )
        assert ok.status_code == 201
        assert (
            client.post(
                "/api/sessions", json={"name": "x"}, headers={"Authorization": "Bearer wrong"}
            ).status_code
            == 401
        )
    engine = make_engine(settings.database_url)
    with make_sessionmaker(engine)() as db:
        (stored,) = db.scalars(select(models.AdminCredential.token_hash)).all()
    engine.dispose()
    assert token not in stored  # only the hash is kept
    with TestClient(create_app(settings, run_orchestrator=False)):
        assert "admin token" not in capsys.readouterr().err  # the second start prints nothing
