"""The CSV export loads without cleaning: a column per parameter, metric and latent reward,
raters by id with their names in a table of their own, and no cell a spreadsheet runs."""

from __future__ import annotations

import csv
import io
import json
import zipfile

from sim.params import PARAM_NAMES
from tests.api.conftest import ADMIN, Server

FORMULA = '=HYPERLINK("http://example.invalid","x")'


def test_the_csv_export_has_a_column_per_value_and_no_formulas(server: Server) -> None:
    c = server.client
    session = server.create_session("csv")
    sid = session["id"]
    rater = server.join(session, name="Ada")
    first = server.next_task(sid, rater)
    assert (
        c.post(
            f"/api/trials/{first['trial']['id']}/scores",
            headers=rater,
            json={"score": 4, "client_id": FORMULA},
        ).status_code
        == 201
    )
    server.wait_until(lambda: server.status(sid)["trial_counts"]["done"] == 3)
    assert c.post(f"/api/sessions/{sid}/synthetic-rater", json={}, headers=ADMIN).status_code == 200
    server.wait_until(lambda: server.status(sid)["n_fits"] == 1)
    c.post(f"/api/sessions/{sid}/state", json={"state": "paused"}, headers=ADMIN)

    zipped = zipfile.ZipFile(
        io.BytesIO(c.get(f"/api/sessions/{sid}/export?format=csv", headers=ADMIN).content)
    )
    tables = {
        name: list(csv.DictReader(io.StringIO(zipped.read(name).decode())))
        for name in zipped.namelist()
    }
    assert sorted(tables) == [
        "feedback.csv",
        "fits.csv",
        "policies.csv",
        "raters.csv",
        "trials.csv",
    ]
    first_batch = [t for t in tables["trials.csv"] if t["batch_index"] == "0"]
    assert len(first_batch) == 3
    for trial in first_batch:
        assert "params" not in trial and "trajectory_path" not in trial
        omega = [float(trial[name]) for name in PARAM_NAMES]  # one number per column
        assert len(omega) == 7
        assert float(trial["latent_reward_std"]) > 0.0
        assert trial["metric_success"] in ("True", "False")
    stored = [row for row in tables["feedback.csv"] if row["score"] == "4"]
    assert [row["client_id"] for row in stored] == ["'" + FORMULA]
    assert "name" not in tables["feedback.csv"][0]  # raters by id only
    assert {(r["id"], r["name"]) for r in tables["raters.csv"]} >= {(stored[0]["rater_id"], "Ada")}


def test_control_characters_are_refused_where_text_comes_in(server: Server) -> None:
    session = server.create_session("text")
    r = server.client.post(
        f"/api/sessions/{session['id']}/raters",
        json={"name": "Ada\nBob", "join_code": session["join_code"]},
    )
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "name", r.text
    assert "U+000A" in r.json()["detail"]
    rater = server.join(session)
    r = server.client.post(
        f"/api/sessions/{session['id']}/undo", headers=rater, json={"client_id": "a\x00b"}
    )
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "client_id", r.text


def test_an_import_refuses_control_characters_as_the_api_does(server: Server) -> None:
    session = server.create_session("import-text")
    server.join(session, name="Ada")
    export = server.client.get(f"/api/sessions/{session['id']}/export", headers=ADMIN).json()
    before = len(server.client.get("/api/sessions", headers=ADMIN).json())
    spoiled = [
        ("session", lambda d: d["session"].__setitem__("name", "pilot\x1b[31m"), "name"),
        ("rater", lambda d: d["raters"][0].__setitem__("name", "Ada\nBob"), "name"),
    ]
    for what, spoil, field in spoiled:
        data = json.loads(json.dumps(export))
        spoil(data)
        r = server.client.post("/api/sessions/import", json=data, headers=ADMIN)
        assert r.status_code == 422, (what, r.text)
        assert field in r.json()["detail"] and "control characters" in r.json()["detail"]
    assert len(server.client.get("/api/sessions", headers=ADMIN).json()) == before
    r = server.client.post("/api/sessions/import", json=export, headers=ADMIN)
    assert r.status_code == 201, r.text  # the same export, unspoiled, imports
