"""Researcher endpoints: studies, participants, deletion, export formats, import round trip."""

from __future__ import annotations

import csv
import io
import json

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.exc import IntegrityError

from server import models as m
from server.cli import database_error_message
from server.db import session_scope
from server.errors import error_response
from tests.server.test_participant_api import enrol, export, full_placements


def finish_participant(client: TestClient, study: str, external_id: str) -> str:
    pid, me = enrol(client, study, external_id)
    for seq, scene_id in enumerate(["abstract_1", "dining"], start=1):
        r = client.post(
            f"/api/participant/scenes/{scene_id}/submit", json={"seq": seq, "placements": full_placements(scene_id)}, headers=me
        )
        assert r.status_code == 200
    assert client.post("/api/participant/finish", headers=me).status_code == 200
    return pid


def test_create_list_update_study(client: TestClient, admin: dict, study: str) -> None:
    listed = client.get("/api/studies", headers=admin).json()
    assert [s["name"] for s in listed] == [study] and listed[0]["scenes"] == ["abstract_1", "dining"]
    r = client.patch(f"/api/studies/{study}", json={"title": "Renamed", "scenes": ["office"]}, headers=admin)
    assert r.status_code == 200 and r.json()["title"] == "Renamed" and r.json()["scenes"] == ["office"]
    enrol(client, study)
    locked = client.patch(f"/api/studies/{study}", json={"scenes": ["dining"]}, headers=admin)
    assert locked.status_code == 409


def test_patch_with_null_for_a_required_field_is_422_and_changes_nothing(client: TestClient, admin: dict, study: str) -> None:
    r = client.patch(f"/api/studies/{study}", json={"status": None, "title": "Changed"}, headers=admin)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "status"]
    after = client.get(f"/api/studies/{study}", headers=admin).json()
    assert after["status"] == "open" and after["title"] != "Changed"
    cleared = client.patch(f"/api/studies/{study}", json={"completion_code": None}, headers=admin)
    assert cleared.status_code == 200 and cleared.json()["completion_code"] is None


def test_bad_study_definitions(client: TestClient, admin: dict, study: str) -> None:
    dup = client.post("/api/studies", json={"name": study, "scenes": ["dining"]}, headers=admin)
    assert dup.status_code == 409
    unknown = client.post("/api/studies", json={"name": "s2", "scenes": ["dining", "garage"]}, headers=admin)
    assert unknown.status_code == 422 and unknown.json()["detail"][0]["loc"] == ["body", "scenes", 1]
    twice = client.post("/api/studies", json={"name": "s3", "scenes": ["dining", "dining"]}, headers=admin)
    assert twice.status_code == 422
    assert (
        client.get("/api/studies", headers=admin).json()[0]["name"] == study
        and len(client.get("/api/studies", headers=admin).json()) == 1
    )


def test_scenes_and_participants_listing(client: TestClient, admin: dict, study: str) -> None:
    scenes = {s["id"] for s in client.get("/api/scenes", headers=admin).json()}
    assert {"abstract_1", "abstract_2", "dining", "office"} <= scenes
    pid = finish_participant(client, study, "A")
    enrol(client, study, "B")
    rows = {p["external_id"]: p for p in client.get(f"/api/studies/{study}/participants", headers=admin).json()}
    assert rows["A"]["participant_id"] == pid and rows["A"]["state"] == "finished" and rows["A"]["scenes_submitted"] == 2
    assert rows["B"]["state"] == "started" and rows["B"]["scenes_submitted"] == 0


def test_delete_participant_removes_their_data(client: TestClient, admin: dict, study: str) -> None:
    gone = finish_participant(client, study, "A")
    kept = finish_participant(client, study, "B")
    r = client.delete(f"/api/studies/{study}/participants/{gone}", headers=admin)
    assert r.status_code == 204
    assert [p["id"] for p in export(client, admin, study)["participants"]] == [kept]
    assert gone not in client.get(f"/api/studies/{study}/export?format=csv", headers=admin).text
    assert client.delete(f"/api/studies/{study}/participants/{gone}", headers=admin).status_code == 404


def test_csv_has_one_row_per_placement(client: TestClient, admin: dict, study: str) -> None:
    finish_participant(client, study, "A")
    rows = list(csv.DictReader(io.StringIO(client.get(f"/api/studies/{study}/export?format=csv", headers=admin).text)))
    assert len(rows) == len(full_placements("abstract_1")) + len(full_placements("dining"))
    fork = next(r for r in rows if r["object"] == "fork")
    expected = next(p for p in full_placements("dining") if p["object"] == "fork")
    assert float(fork["x"]) == expected["x"] and float(fork["yaw"]) == expected["yaw"]


def test_import_round_trips_exactly(client: TestClient, admin: dict, study: str) -> None:
    finish_participant(client, study, "A")
    enrol(client, study, "B")  # a participant without arrangements round-trips too
    original = export(client, admin, study)
    # Imported ids must be new in this database, so import into a copy with fresh ids.
    renamed = json.loads(json.dumps(original).replace('"p_', '"q_'))
    r = client.post("/api/studies/copy/import", json=renamed, headers=admin)
    assert r.status_code == 201, r.text
    assert r.json() == {"study": "copy", "participants": 2, "arrangements": 2, "notes": []}
    copied = export(client, admin, "copy")
    renamed["study"]["name"] = "copy"
    assert copied == renamed


def test_import_refuses_inconsistent_datasets(client: TestClient, admin: dict, study: str) -> None:
    finish_participant(client, study, "A")
    data = export(client, admin, study)
    data["participants"][0]["arrangements"][0]["placements"][0]["object"] = "teapot"
    r = client.post("/api/studies/broken/import", json=data, headers=admin)
    assert r.status_code == 422 and "teapot" in r.text
    assert client.get("/api/studies/broken", headers=admin).status_code == 404


def _first_placement(data: dict) -> dict:
    return data["participants"][0]["arrangements"][0]["placements"][0]


def _scale(factor: float, shift: float = 0.0):
    def change(data: dict) -> None:
        for p in data["participants"]:
            for a in p["arrangements"]:
                for pl in a["placements"]:
                    pl["x"], pl["y"] = pl["x"] * factor + shift, pl["y"] * factor + shift

    return change


# Records that the participant API refuses: an import must refuse each of them too, never store it.
BAD_RECORDS = {
    "placement without x": lambda d: _first_placement(d).pop("x"),
    "x far off the surface": lambda d: _first_placement(d).update(x=1e6),
    "corner-origin copy": _scale(1.0, shift=0.45),
    "centimetre copy": _scale(100.0),
    "submitted with an object unplaced": lambda d: _first_placement(d).update(placed=False),
    "huge z": lambda d: _first_placement(d).update(z=1e308),
    "huge yaw": lambda d: _first_placement(d).update(yaw=-1e308),
    "path-like participant id": lambda d: d["participants"][0].update(id="../../x"),
    "5000-character participant id": lambda d: d["participants"][0].update(id="p" * 5000),
    "revision 2^40": lambda d: d["participants"][0]["arrangements"][0].update(revision=2**40),
    "two participants with one external id": lambda d: d["participants"][1].update(external_id="A"),
    "finished without every scene submitted": lambda d: d["participants"][0]["arrangements"][1].update(state="draft"),
}


@pytest.mark.parametrize("problem", list(BAD_RECORDS))
def test_import_refuses_what_the_participant_api_refuses(client: TestClient, admin: dict, study: str, problem: str) -> None:
    """The whole file is refused with a 422 naming the record; nothing of it is stored."""
    pids = [finish_participant(client, study, "A"), finish_participant(client, study, "B")]
    data = json.loads(json.dumps(export(client, admin, study)).replace('"p_', '"q_'))
    BAD_RECORDS[problem](data)
    r = client.post("/api/studies/copy/import", json=data, headers=admin)
    assert r.status_code == 422, (problem, r.text)
    detail = r.json()["detail"]
    named = json.dumps(detail)
    assert "participants" in named and (
        "q_" in named or any(e["loc"][:3] == ["body", "participants", e["loc"][2]] for e in detail)
    )
    assert "5000" not in named and "e+308" not in named  # the input is not echoed
    assert client.get("/api/studies/copy", headers=admin).status_code == 404
    assert [p["participant_id"] for p in client.get(f"/api/studies/{study}/participants", headers=admin).json()] == pids


def test_a_valid_file_still_imports_and_yaw_is_normalised(client: TestClient, admin: dict, study: str) -> None:
    finish_participant(client, study, "A")
    data = json.loads(json.dumps(export(client, admin, study)).replace('"p_', '"q_'))
    _first_placement(data)["yaw"] = 7.0
    assert client.post("/api/studies/copy/import", json=data, headers=admin).status_code == 201
    assert _first_placement(export(client, admin, "copy"))["yaw"] == pytest.approx(7.0 - 2 * 3.141592653589793)


def test_integrity_conflicts_are_409_without_the_rows(settings) -> None:
    """A unique constraint the checks did not foresee is a 409 naming the conflict, never a 503
    'database unavailable', and neither REST nor the CLI shows the statement's parameters."""

    with pytest.raises(IntegrityError) as caught, session_scope(settings) as session:
        session.add_all([m.ApiKey(name="one", key_hash="secret-hash-1"), m.ApiKey(name="two", key_hash="secret-hash-1")])
        session.flush()
    assert "secret-hash-1" in str(caught.value)  # the driver's text carries the row
    answer = error_response(caught.value)
    assert answer.status_code == 409 and b"unique" in answer.body and b"secret-hash-1" not in answer.body
    message = database_error_message(caught.value)
    assert "unique" in message and "secret-hash-1" not in message and "IntegrityError" not in message
