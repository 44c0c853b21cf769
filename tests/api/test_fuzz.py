"""The API against its own OpenAPI schema (schemathesis): requests generated from the schema,
valid and invalid, answer no 5xx, only declared statuses and content types, and bodies and
headers that match the declared ones.

Bounded: 20 examples per operation, no shrinking beyond Hypothesis's own, no example
database. The app runs without the orchestrator (nothing is simulated): a session with two
of its trials marked done (with an outcome; their files missing) and one rater give the
routes rows to find. `handover bench fuzz` (bench/fuzz.py, whose CHECKS and RATER_ROUTES
these are) runs the same checks at length against a real server.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from schemathesis.python import asgi
from sqlalchemy import update

from app.db import models
from app.main import create_app
from app.settings import Settings
from bench.fuzz import CHECKS, RATER_ROUTES
from sim.metrics import Metrics
from tests.api.conftest import ADMIN, ADMIN_TOKEN, SMALL
from tests.factories import mark_done

MAX_EXAMPLES = 20
# A successful handover's outcome, as a worker stores it (the synthetic rater reads it).
OUTCOME = Metrics(
    success=True,
    failure_kind=None,
    context_true_m_per_s=0.2,
    context_estimated_m_per_s=0.2,
    dynamic=False,
    contact_to_release_s=0.4,
    handover_duration_s=1.6,
    peak_human_force_n=12.0,
    peak_bottle_jerk_m_per_s3=80.0,
    robot_displacement_m=0.3,
    robot_peak_speed_m_per_s=0.4,
    bottle_max_tilt_rad=0.1,
    taker_speed_kept_ratio=None,
    grasp_offset_m=0.01,
    bottle_slip_in_grip_m=0.0,
    duration_s=3.0,
).as_dict()


@pytest.fixture(scope="module")
def seeded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """The app (its lifespan run by schemathesis, in its own event loop) and a rater's
    headers; the lifespan ends with the module."""
    root: Path = tmp_path_factory.mktemp("fuzz")
    settings = Settings(
        database_url=f"sqlite:///{root / 'h.db'}",
        data_dir=root / "data",
        admin_token=ADMIN_TOKEN,
        max_body_bytes=4096,
    )
    app = create_app(settings, run_orchestrator=False)
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    schema.config.generation.update(max_examples=MAX_EXAMPLES, database="none")
    try:
        with asgi.get_client(app) as client:
            session = client.post(
                "/api/sessions", headers=ADMIN, json={"name": "fuzz", "config": SMALL}
            ).json()
            joined = client.post(
                f"/api/sessions/{session['id']}/raters",
                json={"name": "r", "join_code": session["join_code"]},
            )
            with app.state.make_db() as db:
                mark_done(db, [1, 2])
                db.execute(
                    update(models.Trial).where(models.Trial.id.in_([1, 2])).values(metrics=OUTCOME)
                )
                db.commit()
        yield {"schema": schema, "rater": {"Authorization": f"Bearer {joined.json()['token']}"}}
    finally:
        asgi.shutdown_lifespans()


@pytest.fixture(scope="module")
def api_schema(seeded: dict[str, Any]) -> Any:
    return seeded["schema"]


@pytest.fixture(scope="module")
def rater(seeded: dict[str, Any]) -> dict[str, str]:
    return dict(seeded["rater"])


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
def test_the_admin_gets_what_the_schema_says(case: Any) -> None:
    case.call_and_validate(headers=ADMIN, checks=CHECKS)


@schema.include(path_regex=RATER_ROUTES).parametrize()
def test_a_rater_gets_what_the_schema_says(case: Any, rater: dict[str, str]) -> None:
    case.call_and_validate(headers=rater, checks=CHECKS)
