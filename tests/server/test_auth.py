"""Every endpoint without credentials, with another participant's token, and with the right one."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from tests.conftest import bearer
from tests.server.test_participant_api import enrol

PARTICIPANT_ROUTES = [
    ("GET", "/api/participant/me", None),
    ("GET", "/api/participant/scenes/next", None),
    ("GET", "/api/participant/scenes/abstract_1", None),
    ("PUT", "/api/participant/scenes/abstract_1/draft", {"seq": 1, "placements": [{"object": "box_red_s", "x": 0, "y": 0}]}),
    ("POST", "/api/participant/scenes/abstract_1/submit", {"seq": 2, "placements": []}),
    ("POST", "/api/participant/finish", None),
]
RESEARCHER_ROUTES = [
    ("GET", "/api/studies", None),
    ("POST", "/api/studies", {"name": "another", "scenes": ["dining"]}),
    ("GET", "/api/studies/pilot", None),
    ("PATCH", "/api/studies/pilot", {"title": "x"}),
    ("GET", "/api/scenes", None),
    ("GET", "/api/studies/pilot/participants", None),
    ("GET", "/api/studies/pilot/export", None),
    ("GET", "/api/studies/pilot/export?format=csv", None),
    ("DELETE", "/api/studies/pilot/participants/p_000000000000", None),
    ("POST", "/api/studies/other/import", {"study": {"name": "x", "scenes": []}, "scenes": [], "participants": []}),
]


def call(client: TestClient, method: str, url: str, body: dict | None, headers: dict | None):  # noqa: ANN201
    return client.request(method, url, json=body, headers=headers or {})


@pytest.mark.parametrize(("method", "url", "body"), PARTICIPANT_ROUTES + RESEARCHER_ROUTES)
def test_no_credentials_is_401(client: TestClient, study: str, method: str, url: str, body: dict | None) -> None:
    r = call(client, method, url, body, None)
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert call(client, method, url, body, bearer("tsp_not-a-real-token")).status_code == 401


@pytest.mark.parametrize(("method", "url", "body"), RESEARCHER_ROUTES)
def test_participant_token_is_not_a_researcher_key(client: TestClient, study: str, method: str, url: str, body: dict | None) -> None:
    _, me = enrol(client, study)
    assert call(client, method, url, body, me).status_code == 401


@pytest.mark.parametrize(("method", "url", "body"), PARTICIPANT_ROUTES)
def test_researcher_key_is_not_a_participant_token(client: TestClient, admin: dict, study: str, method: str, url: str, body: dict | None) -> None:
    assert call(client, method, url, body, admin).status_code == 401


def test_a_token_only_ever_reaches_its_own_participant(client: TestClient, admin: dict, study: str) -> None:
    alice, alice_h = enrol(client, study, "alice")
    bob, bob_h = enrol(client, study, "bob")
    client.put("/api/participant/scenes/abstract_1/draft", json={"seq": 1, "placements": [{"object": "box_red_s", "x": 0.2, "y": 0}]}, headers=alice_h)
    assert client.get("/api/participant/me", headers=bob_h).json()["participant_id"] == bob
    assert client.get("/api/participant/scenes/abstract_1", headers=bob_h).json()["arrangement"]["placements"] == []
    client.put("/api/participant/scenes/abstract_1/draft", json={"seq": 9, "placements": []}, headers=bob_h)
    alices = client.get("/api/participant/scenes/abstract_1", headers=alice_h).json()["arrangement"]
    assert alices["seq"] == 1 and alices["placements"][0]["x"] == 0.2


@pytest.mark.parametrize(("method", "url", "body"), [r for r in RESEARCHER_ROUTES if r[0] == "GET"])
def test_researcher_key_works_and_revoked_key_does_not(client: TestClient, settings, admin: dict, study: str, method: str, url: str, body) -> None:  # noqa: ANN001
    from server import crud
    from server.db import session_scope

    assert call(client, method, url, body, admin).status_code == 200
    with session_scope(settings) as session:
        assert crud.revoke_api_keys(session, "tester") == 1
    r = call(client, method, url, body, admin)
    assert r.status_code == 401 and "revoked" in r.json()["detail"]


def test_tokens_are_stored_only_as_hashes(client: TestClient, settings, study: str) -> None:  # noqa: ANN001
    from sqlalchemy import select

    from server import models as m
    from server.db import session_scope

    response = client.post(f"/api/studies/{study}/enrol", json={"consent": True})
    token = response.json()["token"]
    assert len(token) >= 4 + 43  # prefix + 256 bits in url-safe base64
    with session_scope(settings) as session:
        hashes = session.scalars(select(m.ParticipantToken.token_hash)).all()
    assert token not in hashes and len(hashes) == 1 and len(hashes[0]) == 64
