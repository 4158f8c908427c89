"""The participant's path through a study, and what bad input does (nothing stored)."""

from __future__ import annotations

import json
import math

import pytest
from fastapi.testclient import TestClient

from server.crud import SEQ_STEP
from server.ui.api_client import RestClient
from server.ui.session import Autosaver
from sim_scenes.catalog import get_scene
from tests.kit.api import bearer
from tests.kit.driver import wait_until


def enrol(client: TestClient, study: str, external_id: str | None = None) -> tuple[str, dict[str, str]]:
    response = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "external_id": external_id})
    assert response.status_code in (200, 201), response.text
    body = response.json()
    return body["participant_id"], bearer(body["token"])


def full_placements(scene_id: str) -> list[dict]:
    """Every object of the scene on a grid inside the surface."""
    scene = get_scene(scene_id)
    n = len(scene.objects)
    return [
        {"object": o.id, "x": -scene.surface.width / 3 + (i % 4) * 0.1, "y": -0.2 + (i // 4) * 0.1, "yaw": 0.1 * i}
        for i, o in enumerate(scene.objects[:n])
    ]


def export(client: TestClient, admin: dict, study: str) -> dict:
    response = client.get(f"/api/studies/{study}/export", headers=admin)
    assert response.status_code == 200
    return response.json()


def test_whole_study(client: TestClient, admin: dict, study: str) -> None:
    pid, me = enrol(client, study, "PROLIFIC-1")
    first = client.get("/api/participant/scenes/next", headers=me).json()
    assert first["scene"]["id"] == "abstract_1" and first["position"] == 0 and first["total"] == 2
    for seq, scene_id in enumerate(["abstract_1", "dining"], start=1):
        placements = full_placements(scene_id)
        r = client.put(f"/api/participant/scenes/{scene_id}/draft", json={"seq": seq, "placements": placements[:2]}, headers=me)
        assert r.json() == {"seq": seq, "revision": 1, "applied": True, "state": "draft"}
        r = client.post(
            f"/api/participant/scenes/{scene_id}/submit", json={"seq": seq + 10, "placements": placements}, headers=me
        )
        assert r.status_code == 200 and r.json()["state"] == "submitted"
    assert client.get("/api/participant/scenes/next", headers=me).json()["scene"] is None
    done = client.post("/api/participant/finish", headers=me)
    assert done.status_code == 200 and done.json()["completion_code"] == "C0DE42"

    data = export(client, admin, study)
    (participant,) = data["participants"]
    assert participant["id"] == pid and participant["state"] == "finished"
    dining = next(a for a in participant["arrangements"] if a["scene"] == "dining")
    stored = {p["object"]: (p["x"], p["y"], p["yaw"]) for p in dining["placements"]}
    assert stored == {p["object"]: (p["x"], p["y"], p["yaw"]) for p in full_placements("dining")}


def test_a_known_external_id_never_opens_the_existing_participant(client: TestClient, admin: dict, study: str) -> None:
    """An attacker who knows (or guesses) someone's external id gets a 409
    naming what to do, never that participant's id or a token; their draft stays theirs."""
    first, me = enrol(client, study, "PID-7")
    draft = {"seq": 1, "placements": full_placements("abstract_1")[:2]}
    assert client.put("/api/participant/scenes/abstract_1/draft", json=draft, headers=me).json()["applied"]
    for resume_token in (None, "tsp_" + "x" * 43, enrol(client, study, "PID-8")[1]["Authorization"][7:]):
        takeover = client.post(
            f"/api/studies/{study}/enrol", json={"consent": True, "external_id": "PID-7", "resume_token": resume_token}
        )
        assert takeover.status_code == 409, takeover.text
        assert "resume link" in takeover.json()["detail"] and first not in takeover.text and "token" not in takeover.json()
    rows = {p["external_id"]: p for p in client.get(f"/api/studies/{study}/participants", headers=admin).json()}
    assert set(rows) == {"PID-7", "PID-8"} and rows["PID-7"]["participant_id"] == first


def test_the_browser_holding_a_token_enrols_its_id_again(client: TestClient, study: str) -> None:
    first, me = enrol(client, study, "PID-7")
    again = client.post(
        f"/api/studies/{study}/enrol", json={"consent": True, "external_id": "PID-7", "resume_token": me["Authorization"][7:]}
    )
    assert again.status_code == 200 and again.json()["participant_id"] == first
    assert client.get("/api/participant/me", headers=bearer(again.json()["token"])).json()["participant_id"] == first


def test_resume_link_opens_the_participant_once(client: TestClient, admin: dict, study: str) -> None:
    pid, me = enrol(client, study, "PID-9")
    client.put(
        "/api/participant/scenes/abstract_1/draft", json={"seq": 3, "placements": full_placements("abstract_1")[:1]}, headers=me
    )
    link = client.post(f"/api/studies/{study}/participants/{pid}/resume-link", headers=admin)
    assert link.status_code == 201, link.text
    assert link.json()["url"].startswith(f"http://testserver/study/{study}?resume=")
    ticket = link.json()["url"].split("resume=")[1]
    assert client.post("/api/handoff/redeem", json={"kind": "participant", "ticket": ticket}).status_code == 404
    redeemed = client.post("/api/handoff/redeem", json={"kind": "resume", "ticket": ticket})
    assert redeemed.status_code == 200 and redeemed.json()["study"] == study
    other_device = bearer(redeemed.json()["token"])
    assert client.get("/api/participant/scenes/next", headers=other_device).json()["arrangement"]["seq"] == 3
    assert client.post("/api/handoff/redeem", json={"kind": "resume", "ticket": ticket}).status_code == 404  # used up
    assert client.post(f"/api/studies/{study}/participants/p_unknown/resume-link", headers=admin).status_code == 404
    assert client.post(f"/api/studies/{study}/participants/{pid}/resume-link").status_code == 401


def test_prolific_study_and_session_ids_are_exported(client: TestClient, admin: dict, study: str) -> None:
    body = {"consent": True, "external_id": "5f1d", "prolific_study_id": "60aa01", "prolific_session_id": "s-77"}
    assert client.post(f"/api/studies/{study}/enrol", json=body).status_code == 201
    (row,) = client.get(f"/api/studies/{study}/participants", headers=admin).json()
    assert (row["prolific_study_id"], row["prolific_session_id"]) == ("60aa01", "s-77")
    (exported,) = export(client, admin, study)["participants"]
    assert (exported["prolific_study_id"], exported["prolific_session_id"]) == ("60aa01", "s-77")
    bad = client.post(f"/api/studies/{study}/enrol", json={**body, "external_id": "x", "prolific_session_id": "<script>"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"][-1] == "prolific_session_id"


def test_resume_returns_the_draft(client: TestClient, study: str) -> None:
    _, me = enrol(client, study)
    placements = full_placements("abstract_1")[:3]
    client.put("/api/participant/scenes/abstract_1/draft", json={"seq": 5, "placements": placements}, headers=me)
    resumed = client.get("/api/participant/scenes/next", headers=me).json()["arrangement"]
    assert resumed["seq"] == 5 and resumed["revision"] == 1
    assert [p["object"] for p in resumed["placements"]] == [p["object"] for p in placements]


def test_replays_and_out_of_order_saves_never_go_backwards(client: TestClient, study: str) -> None:
    _, me = enrol(client, study)
    url = "/api/participant/scenes/abstract_1/draft"
    newer = [{"object": "box_red_s", "x": 0.3, "y": 0.0}]
    older = [{"object": "box_red_s", "x": -0.3, "y": 0.0}]
    assert client.put(url, json={"seq": 3, "placements": newer}, headers=me).json()["applied"] is True
    late = client.put(url, json={"seq": 2, "placements": older}, headers=me).json()
    replay = client.put(url, json={"seq": 3, "placements": older}, headers=me).json()
    assert late["applied"] is False and replay["applied"] is False and replay["revision"] == 1
    stored = client.get("/api/participant/scenes/abstract_1", headers=me).json()["arrangement"]["placements"]
    assert stored[0]["x"] == 0.3


def test_no_seq_a_token_sends_locks_the_scene(client: TestClient, study: str) -> None:
    """The schema's largest seq, huge jumps and a walk up in the largest allowed
    steps never leave the participant's own client unable to save and submit."""

    _, me = enrol(client, study)
    url = "/api/participant/scenes/abstract_1/draft"
    junk = [{"object": "box_red_s", "x": 0.1, "y": 0.1}]
    for seq in (2**31 - 1, 2**53 - 1, SEQ_STEP + 1):
        refused = client.put(url, json={"seq": seq, "placements": junk}, headers=me)
        assert refused.status_code == 409 and "continue from 1" in refused.json()["detail"]
    for seq in (2**53, "7", 7.0, True):
        assert client.put(url, json={"seq": seq, "placements": junk}, headers=me).status_code == 422
    for step in range(1, 6):  # the attacker's fastest walk: +SEQ_STEP per request
        assert client.put(url, json={"seq": step * SEQ_STEP, "placements": junk}, headers=me).json()["applied"]

    # The 3D app's autosaver, started from the seq it loaded before the walk, catches up.
    statuses: list[str] = []
    placements = full_placements("abstract_1")
    saver = Autosaver(RestClient(client, me["Authorization"][7:]), "abstract_1", 0, lambda: placements, statuses.append)
    try:
        saver.changed()
        wait_until(lambda: statuses and statuses[-1] == "saved", what="the honest save applied")
        answer = saver.submit()
    finally:
        saver.stop()
    assert answer["state"] == "submitted" and answer["seq"] == 5 * SEQ_STEP + 2
    stored = client.get("/api/participant/scenes/abstract_1", headers=me).json()["arrangement"]
    assert stored["state"] == "submitted" and {p["object"] for p in stored["placements"]} == {p["object"] for p in placements}


@pytest.mark.parametrize(
    ("placement", "field", "words"),
    [
        ({"object": "teapot", "x": 0, "y": 0}, "object", "not in scene"),
        ({"object": "box_red_s", "x": 0.9, "y": 0}, "x", "outside the surface"),
        ({"object": "box_red_s", "x": 0, "y": -0.8}, "y", "outside the surface"),
        ({"object": "box_red_s", "x": math.inf, "y": 0}, "x", "finite"),
        ({"object": "box_red_s", "x": 0, "y": 0, "colour": "red"}, "colour", "Extra inputs"),
        ({"object": "box_red_s", "x": "left", "y": 0}, "x", "number"),
        # values the schema allows, but no pose on a surface has
        ({"object": "box_red_s", "x": 0, "y": 0, "z": 1e308}, "z", "less than or equal to 5"),
        ({"object": "box_red_s", "x": 0, "y": 0, "yaw": -1e308}, "yaw", "greater than or equal to -1000"),
        ({"object": "box_red_s", "y": 0}, 1, "a placed object needs x"),
    ],
)
def test_bad_placement_names_the_field_and_stores_nothing(
    client: TestClient, admin: dict, study: str, placement: dict, field: str, words: str
) -> None:
    _, me = enrol(client, study)
    good = {"object": "box_blue_m", "x": 0.1, "y": 0.1}
    payload = json.dumps({"seq": 1, "placements": [good, placement]})  # inf is written as Infinity
    r = client.put(
        "/api/participant/scenes/abstract_1/draft", content=payload, headers={**me, "content-type": "application/json"}
    )
    assert r.status_code == 422
    (error,) = r.json()["detail"]
    assert error["loc"][-1] == field and words.lower() in error["msg"].lower()
    assert export(client, admin, study)["participants"][0]["arrangements"] == []


def test_yaw_is_stored_in_minus_pi_to_pi(client: TestClient, study: str) -> None:
    _, me = enrol(client, study)
    turns = [
        {"object": "box_red_s", "x": 0, "y": 0, "yaw": 7.0},
        {"object": "box_blue_m", "x": 0.2, "y": 0, "yaw": -3 * math.pi / 2},
    ]
    client.put("/api/participant/scenes/abstract_1/draft", json={"seq": 1, "placements": turns}, headers=me)
    stored = client.get("/api/participant/scenes/abstract_1", headers=me).json()["arrangement"]["placements"]
    assert [p["yaw"] for p in stored] == pytest.approx([7.0 - 2 * math.pi, math.pi / 2])


def test_duplicate_object_is_refused(client: TestClient, study: str) -> None:
    _, me = enrol(client, study)
    dup = [{"object": "box_red_s", "x": 0, "y": 0}, {"object": "box_red_s", "x": 0.1, "y": 0}]
    r = client.put("/api/participant/scenes/abstract_1/draft", json={"seq": 1, "placements": dup}, headers=me)
    assert r.status_code == 422 and "twice" in r.json()["detail"][0]["msg"]


def test_submit_needs_every_object_placed(client: TestClient, study: str) -> None:
    _, me = enrol(client, study)
    partial = full_placements("abstract_1")[:-1]
    r = client.post("/api/participant/scenes/abstract_1/submit", json={"seq": 1, "placements": partial}, headers=me)
    assert r.status_code == 422 and get_scene("abstract_1").objects[-1].id in r.json()["detail"][0]["msg"]


def test_scene_not_in_study_is_404(client: TestClient, study: str) -> None:
    _, me = enrol(client, study)
    r = client.put("/api/participant/scenes/office/draft", json={"seq": 1, "placements": []}, headers=me)
    assert r.status_code == 404 and "office" in r.json()["detail"]


def test_writes_after_submit_and_after_finish_are_refused(client: TestClient, study: str) -> None:
    _, me = enrol(client, study)
    for seq, scene_id in enumerate(["abstract_1", "dining"], start=1):
        client.post(
            f"/api/participant/scenes/{scene_id}/submit", json={"seq": seq, "placements": full_placements(scene_id)}, headers=me
        )
    again = client.put("/api/participant/scenes/dining/draft", json={"seq": 50, "placements": []}, headers=me)
    assert again.status_code == 409 and "submitted" in again.json()["detail"]
    assert client.post("/api/participant/finish", headers=me).status_code == 200
    late = client.post(
        "/api/participant/scenes/dining/submit", json={"seq": 60, "placements": full_placements("dining")}, headers=me
    )
    assert late.status_code == 409 and "finished" in late.json()["detail"]


def test_finish_before_all_scenes_is_refused(client: TestClient, study: str) -> None:
    _, me = enrol(client, study)
    r = client.post("/api/participant/finish", headers=me)
    assert r.status_code == 409 and "abstract_1" in r.json()["detail"]


def test_enrol_needs_consent_and_an_open_study(client: TestClient, admin: dict, study: str) -> None:
    assert client.post(f"/api/studies/{study}/enrol", json={"consent": False}).status_code == 422
    assert client.post("/api/studies/nosuch/enrol", json={"consent": True}).status_code == 404
    client.patch(f"/api/studies/{study}", json={"status": "closed"}, headers=admin)
    closed = client.post(f"/api/studies/{study}/enrol", json={"consent": True})
    assert closed.status_code == 409 and "closed" in closed.json()["detail"]


def test_oversized_body_is_413_and_stores_nothing(client: TestClient, admin: dict, study: str) -> None:
    _, me = enrol(client, study)
    huge = '{"seq": 1, "placements": [], "pad": "' + "x" * 300_000 + '"}'
    r = client.put("/api/participant/scenes/abstract_1/draft", content=huge, headers={**me, "content-type": "application/json"})
    assert r.status_code == 413 and "limit" in r.json()["detail"]
    assert export(client, admin, study)["participants"][0]["arrangements"] == []


def test_a_save_with_any_other_credential_is_401_and_stores_nothing(client: TestClient, admin: dict, study: str) -> None:
    _, me = enrol(client, study)
    body = {"seq": 1, "placements": full_placements("dining")}
    for headers in (admin, bearer("tsp_" + "0" * 43), {"Authorization": "Basic eDp5"}, {}):
        for method, path in (("PUT", "draft"), ("POST", "submit")):
            r = client.request(method, f"/api/participant/scenes/dining/{path}", json=body, headers=headers)
            assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", (headers, r.text)
    stored = client.get("/api/participant/scenes/dining", headers=me).json()["arrangement"]
    assert stored["revision"] == 0 and stored["placements"] == []
