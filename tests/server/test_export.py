"""The export is complete and exact; deletion removes a participant everywhere; researcher
actions are audited.

75 participants in every state (enrolled only, one draft with unplaced objects, one scene
submitted, all submitted and finished; with and without external ids; simulated or not) are
written through the API; the JSON and the CSV export are compared with what was written, row for
row and float for float, on SQLite and PostgreSQL.
"""

from __future__ import annotations

import csv
import io
import random
from datetime import datetime, timezone

from fastapi.testclient import TestClient
from sqlalchemy import select

from server import crud
from server import models as m
from server.db import session_scope
from server.security import hash_secret, new_public_id, new_secret
from sim_scenes.catalog import get_scene
from tests.kit.api import bearer
from tests.server.test_security import everything_stored

PARTICIPANTS = 75
SCENES = ["abstract_1", "dining"]  # the `study` fixture's scenes, in order


def random_placements(scene_id: str, rng: random.Random, all_placed: bool) -> list[dict]:
    scene = get_scene(scene_id)
    half_w, half_d = scene.surface.width / 2 - 0.01, scene.surface.depth / 2 - 0.01
    out = []
    for obj in scene.objects:
        placed = all_placed or rng.random() < 0.7
        out.append(
            {
                "object": obj.id,
                "x": rng.uniform(-half_w, half_w) if placed else 2.5,
                "y": rng.uniform(-half_d, half_d),
                "z": 0.0,
                "yaw": rng.uniform(-3.14159, 3.14159),
                "placed": placed,
            }
        )
    return out


def write_participant(client: TestClient, study: str, i: int, researcher: dict) -> tuple[str, dict]:
    """Enrol participant i and write a state chosen by i; returns (id, what was written)."""
    rng = random.Random(i)
    external_id = None if i % 7 == 0 else f"prolific-{i:03d}"
    simulated = i % 4 == 0
    body = {"consent": True, "external_id": external_id, "simulated": simulated}
    r = client.post(f"/api/studies/{study}/enrol", json=body, headers=researcher if simulated else None)
    assert r.status_code == 201, r.text
    pid, headers = r.json()["participant_id"], bearer(r.json()["token"])
    written = {"external_id": external_id, "simulated": simulated, "state": "started", "arrangements": {}}
    kind = i % 5

    def save(scene_id: str, seq: int, submit: bool, placements: list[dict]) -> None:
        url = f"/api/participant/scenes/{scene_id}/" + ("submit" if submit else "draft")
        r = client.request("POST" if submit else "PUT", url, json={"seq": seq, "placements": placements}, headers=headers)
        assert r.status_code == 200 and r.json()["applied"], r.text
        written["arrangements"][scene_id] = {
            "state": "submitted" if submit else "draft",
            "revision": seq,
            "placements": placements,
        }

    if kind >= 1:
        save("abstract_1", 1, False, random_placements("abstract_1", rng, all_placed=False))
    if kind >= 2:
        save("abstract_1", 2, True, random_placements("abstract_1", rng, all_placed=True))
        save("dining", 1, False, random_placements("dining", rng, all_placed=False))
    if kind >= 3:
        save("dining", 2, False, random_placements("dining", rng, all_placed=False))
        save("dining", 3, True, random_placements("dining", rng, all_placed=True))
        assert client.post("/api/participant/finish", headers=headers).status_code == 200
        written["state"] = "finished"
    return pid, written


def test_a_75_participant_export_is_complete_and_exact(client: TestClient, admin: dict, study: str) -> None:
    started = datetime.now(timezone.utc)
    written = dict(write_participant(client, study, i, admin) for i in range(PARTICIPANTS))
    data = client.get(f"/api/studies/{study}/export", headers=admin).json()
    assert data["study"]["scenes"] == SCENES and [s["id"] for s in data["scenes"]] == SCENES
    exported = {p["id"]: p for p in data["participants"]}
    assert len(data["participants"]) == len(exported) == PARTICIPANTS and set(exported) == set(written)
    for pid, expected in written.items():
        got = exported[pid]
        fields = ("external_id", "simulated", "state")
        assert [got[f] for f in fields] == [expected[f] for f in fields]
        assert datetime.fromisoformat(got["started_at"]) >= started.replace(microsecond=0)
        assert (got["finished_at"] is not None) == (expected["state"] == "finished")
        assert [a["scene"] for a in got["arrangements"]] == [s for s in SCENES if s in expected["arrangements"]]
        for a in got["arrangements"]:
            want = expected["arrangements"][a["scene"]]
            assert (a["state"], a["revision"], a["scene_version"]) == (want["state"], want["revision"], 1)
            assert a["placements"] == want["placements"]  # every row, every float, in order

    rows = list(csv.DictReader(io.StringIO(client.get(f"/api/studies/{study}/export?format=csv", headers=admin).text)))
    expected_rows = [
        {
            "study": study,
            "participant_id": pid,
            "external_id": w["external_id"] or "",
            "simulated": str(int(w["simulated"])),
            "participant_state": w["state"],
            "scene": scene,
            "scene_version": "1",
            "arrangement_state": a["state"],
            "revision": str(a["revision"]),
            "object": p["object"],
            "x": repr(p["x"]),
            "y": repr(p["y"]),
            "z": repr(p["z"]),
            "yaw": repr(p["yaw"]),
            "placed": str(int(p["placed"])),
            "prolific_study_id": "",
            "prolific_session_id": "",
            "test_run": "0",
            "consent_version": "1",
        }
        for pid, w in written.items()
        for scene in SCENES
        if scene in w["arrangements"]
        for a in [w["arrangements"][scene]]
        for p in a["placements"]
    ]

    def key(row: dict) -> tuple:
        return row["participant_id"], SCENES.index(row["scene"]), row["object"]

    assert sorted(rows, key=key) == sorted(expected_rows, key=key)


def test_deleting_a_participant_removes_them_from_every_export_and_table(
    client: TestClient, settings, admin: dict, study: str
) -> None:
    ids = [write_participant(client, study, i, admin)[0] for i in (3, 4, 8)]  # finished, finished, finished
    doomed = ids[0]
    with session_scope(settings) as session:  # the participant also rates in a rating round
        participant = session.scalar(select(m.ParticipantRow).where(m.ParticipantRow.public_id == doomed))
        doomed_pk, external_id = participant.id, participant.external_id
        round_ = m.RatingRound(name="round", study_id=participant.study_id)
        session.add(round_)
        session.flush()
        rater = m.Rater(
            public_id=new_public_id("r"), round_id=round_.id, participant_id=doomed_pk, token_hash=hash_secret(new_secret("tsr_"))
        )
        session.add(rater)
        session.flush()
        session.add(
            m.RatingItem(
                public_id=new_public_id("i"),
                rater_id=rater.id,
                position=0,
                experiment="known-scene",
                scene_pk=participant.arrangements[0].scene_pk,
                method="NeatNet",
                poses={},
            )
        )
        arrangement_ids = [a.id for a in participant.arrangements]
        rater_pk = rater.id
    assert client.delete(f"/api/studies/{study}/participants/{doomed}", headers=admin).status_code == 204
    assert client.delete(f"/api/studies/{study}/participants/{doomed}", headers=admin).status_code == 404

    exports = [client.get(f"/api/studies/{study}/export?format={f}", headers=admin).text for f in ("json", "csv")]
    listing = client.get(f"/api/studies/{study}/participants", headers=admin).text
    for text in [*exports, listing]:
        assert doomed not in text and external_id not in text
        assert all(other in text for other in ids[1:])  # the others are all still there
    with session_scope(settings) as session:
        leftovers = {
            "participants": session.scalar(select(m.ParticipantRow.id).where(m.ParticipantRow.id == doomed_pk)),
            "tokens": session.scalar(select(m.ParticipantToken.id).where(m.ParticipantToken.participant_id == doomed_pk)),
            "arrangements": session.scalar(select(m.ArrangementRow.id).where(m.ArrangementRow.participant_id == doomed_pk)),
            "placements": session.scalar(select(m.PlacementRow.id).where(m.PlacementRow.arrangement_id.in_(arrangement_ids))),
            "raters": session.scalar(select(m.Rater.id).where(m.Rater.id == rater_pk)),
            "rating items": session.scalar(select(m.RatingItem.id).where(m.RatingItem.rater_id == rater_pk)),
        }
        audit_targets = session.scalars(select(m.AuditEvent.target)).all()
    assert all(v is None for v in leftovers.values()), leftovers
    stored = everything_stored(settings.database_url)
    assert external_id not in stored
    # The random public id survives only in the audit record of the deletion itself (it names
    # nothing once the data is gone, and proves the erasure was done).
    assert stored.count(doomed) == sum(doomed in t for t in audit_targets) == 1


def test_researcher_actions_are_in_the_audit_log(client: TestClient, settings, admin: dict, study: str) -> None:
    with session_scope(settings) as session:
        colleague = bearer(crud.create_api_key(session, "colleague"))
    pid = write_participant(client, study, 1, admin)[0]
    before = datetime.now(timezone.utc)
    client.patch(f"/api/studies/{study}", json={"title": "Renamed"}, headers=admin)
    client.get(f"/api/studies/{study}/export?format=csv", headers=colleague)
    client.delete(f"/api/studies/{study}/participants/{pid}", headers=colleague)
    after = datetime.now(timezone.utc)
    log = client.get("/api/audit", headers=admin).json()
    assert [(e["actor"], e["action"]) for e in log[:4]] == [
        ("colleague", "delete_participant"),
        ("colleague", "export_csv"),
        ("tester", "update_study"),
        ("tester", "create_study"),
    ]
    assert log[0]["target"] == f"{study}/{pid}" and "title" in log[2]["target"] and log[3]["target"] == study
    for entry in log[:3]:
        assert before <= datetime.fromisoformat(entry["at"]) <= after
    assert client.get("/api/audit?limit=1", headers=admin).json() == log[:1]
    assert client.get("/api/audit", headers=bearer("tsp_nope")).status_code == 401
