"""The authorisation matrix, generated from the app itself.

Every operation of the OpenAPI schema is called with each of: no credentials, a participant's
token, another participant's token, a rater's token, a researcher key. The expected answer
comes from the operation's rule in tests/server/access.py: the accepted credential gets past the
door (anything but 401/403), every other one gets 401. An operation without a rule fails, so a
new endpoint cannot ship without a decision; so does a route hidden from the schema that is not
one of the known page routes. Participant answers never carry another participant's id.
"""

from __future__ import annotations

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from sqlalchemy import select

from server import crud
from server import models as m
from server.db import session_scope
from server.security import hash_secret, new_public_id, new_secret
from tests.kit.api import bearer
from tests.server.access import ADMIN_ONLY, is_hidden_page, reaches_one_study, rule_for
from tests.server.test_participant_api import enrol

CREDENTIALS = ["none", "participant", "other participant", "rater", "researcher", "scoped key", "other study's key"]
# Operations that check a present credential together with their database work, after the body
# is validated (the hot paths: one worker thread per request). A request without any credential
# is still a 401 first; a wrong one with an invalid body learns only the public body schema from
# the 422. They are called with a valid body, so the matrix still checks who gets in.
VALID_BODIES = {
    ("POST", "/predict"): {"study": "pilot", "target": {"scene": "dining"}},
    ("PUT", "/api/participant/scenes/{scene}/draft"): {"seq": 1, "placements": []},
    ("POST", "/api/participant/scenes/{scene}/submit"): {"seq": 1, "placements": []},
}


def make_rater(settings) -> tuple[str, str, str]:
    """A rating round on the study with one rater and one item: (round name, item id, token)."""
    token = new_secret("tsr_")
    with session_scope(settings) as session:
        study = crud.get_study(session, "pilot")
        round_ = m.RatingRound(name="round-1", study_id=study.id)
        session.add(round_)
        session.flush()
        rater = m.Rater(public_id=new_public_id("r"), round_id=round_.id, token_hash=hash_secret(token))
        session.add(rater)
        session.flush()
        item = m.RatingItem(
            public_id=new_public_id("i"),
            rater_id=rater.id,
            position=0,
            experiment="known-scene",
            scene_pk=study.scene_links[0].scene_pk,
            method="Mean-Position",
            poses={},
        )
        session.add(item)
        return round_.name, item.public_id, token


def operations(client: TestClient) -> list[tuple[str, str]]:
    document = client.app.openapi()
    return [(method.upper(), path) for path, ops in document["paths"].items() for method in ops]


def test_every_operation_has_an_access_rule(client: TestClient) -> None:
    missing = [f"{method} {path}" for method, path in operations(client) if rule_for(method, path) is None]
    assert not missing, f"add a rule to tests/server/access.py for: {missing}"
    in_schema = {path for _, path in operations(client)}
    hidden = [r.path for r in client.app.routes if isinstance(r, APIRoute) and r.path not in in_schema]
    unknown = [p for p in hidden if not is_hidden_page(p)]
    assert not unknown, f"routes outside the OpenAPI schema without a rule: {unknown}"


def test_authorisation_matrix(client: TestClient, settings, admin: dict, study: str) -> None:
    alice, alice_headers = enrol(client, study, "alice")
    bob, bob_headers = enrol(client, study, "bob")
    round_name, item_id, rater_token = make_rater(settings)
    with session_scope(settings) as session:
        scoped, other = crud.create_api_key(session, "pilot only", [study]), crud.create_api_key(session, "other", ["other"])
        throwaway = crud.new_api_key(session, "to be revoked")[0].id  # what POST /api/keys/{key_id}/revoke may revoke
    headers = {
        "none": {},
        "participant": alice_headers,
        "other participant": bob_headers,
        "rater": bearer(rater_token),
        "researcher": admin,
        "scoped key": bearer(scoped),
        "other study's key": bearer(other),
    }
    names = {
        "study": study,
        "scene": "abstract_1",
        "participant_id": "p_000000000000",
        "name": round_name,
        "item_id": item_id,
        "version": "1",
        "key_id": throwaway,
    }
    mismatches, table = [], []
    for method, template in operations(client):
        rule = rule_for(method, template)
        path = template.format(**names)
        row = []
        for credential in CREDENTIALS:
            r = client.request(method, path, headers=headers[credential], json=VALID_BODIES.get((method, template)))
            row.append(r.status_code)
            accepted = rule == "none" or credential == rule or (rule == "participant" and credential == "other participant")
            if rule == "researcher" and credential in ("scoped key", "other study's key"):
                mismatches += _scoped_mismatches(method, template, credential, r, study)
                continue
            if accepted and r.status_code in (401, 403):
                mismatches.append(f"{method} {template} with {credential}: {r.status_code}, expected to get in")
            if not accepted and r.status_code != 401:
                mismatches.append(f"{method} {template} with {credential}: {r.status_code}, expected 401")
            if r.status_code >= 500:
                mismatches.append(f"{method} {template} with {credential}: {r.status_code} {r.text[:100]}")
            if credential == "other participant" and rule == "participant" and alice in r.text:
                mismatches.append(f"{method} {template}: bob's token saw alice's participant id")
        table.append(f"{method:6} {template:55} {rule:11} " + " ".join(f"{s:>4}" for s in row))
    print("\n" + " " * 75 + "  ".join(c[:5] for c in CREDENTIALS) + "\n" + "\n".join(table))
    assert not mismatches, "\n".join(mismatches)


def _scoped_mismatches(method: str, template: str, credential: str, r, study: str) -> list[str]:
    """A study-scoped key: its own study as an admin key would, never the audit log (403), and
    any other study's routes as if the study did not exist (404, nothing of it in the answer)."""
    where = f"{method} {template} with {credential}: {r.status_code}"
    if (method, template) in ADMIN_ONLY:
        return [] if r.status_code == 403 else [f"{where}, expected 403"]
    if r.status_code >= 500:
        return [f"{where} {r.text[:100]}"]
    if credential == "scoped key":
        return [f"{where}, expected to get in"] if r.status_code in (401, 403) else []
    if reaches_one_study(method, template):
        return [] if r.status_code in (404, 422) and study not in r.text.replace(f"'{study}'", "") else [f"{where}, expected 404"]
    return (
        [f"{where}, expected to get in and see no other study"] if r.status_code in (401, 403) or f'"{study}"' in r.text else []
    )


def test_a_token_only_ever_reaches_its_own_participant(client: TestClient, admin: dict, study: str) -> None:
    alice, alice_h = enrol(client, study, "alice")
    bob, bob_h = enrol(client, study, "bob")
    client.put(
        "/api/participant/scenes/abstract_1/draft",
        json={"seq": 1, "placements": [{"object": "box_red_s", "x": 0.2, "y": 0}]},
        headers=alice_h,
    )
    assert client.get("/api/participant/me", headers=bob_h).json()["participant_id"] == bob
    assert client.get("/api/participant/scenes/abstract_1", headers=bob_h).json()["arrangement"]["placements"] == []
    client.put("/api/participant/scenes/abstract_1/draft", json={"seq": 9, "placements": []}, headers=bob_h)
    alices = client.get("/api/participant/scenes/abstract_1", headers=alice_h).json()["arrangement"]
    assert alices["seq"] == 1 and alices["placements"][0]["x"] == 0.2


@pytest.mark.parametrize("url", ["/api/studies", "/api/studies/pilot", "/api/studies/pilot/export", "/api/audit"])
def test_researcher_key_works_and_revoked_key_does_not(client: TestClient, settings, admin: dict, study: str, url: str) -> None:
    assert client.get(url, headers=admin).status_code == 200
    with session_scope(settings) as session:
        assert crud.revoke_api_keys(session, "tester") == 1
    r = client.get(url, headers=admin)
    assert r.status_code == 401 and "revoked" in r.json()["detail"]


def test_revoking_one_key_leaves_the_others_working(client: TestClient, settings, admin: dict, study: str) -> None:
    with session_scope(settings) as session:
        other = crud.create_api_key(session, "colleague")
        crud.revoke_api_keys(session, "tester")
    assert client.get("/api/studies", headers=admin).status_code == 401
    assert client.get("/api/studies", headers=bearer(other)).status_code == 200


def test_tokens_are_stored_only_as_hashes(client: TestClient, settings, study: str) -> None:
    response = client.post(f"/api/studies/{study}/enrol", json={"consent": True})
    token = response.json()["token"]
    assert len(token) >= 4 + 43  # prefix + 256 bits in url-safe base64
    with session_scope(settings) as session:
        hashes = session.scalars(select(m.ParticipantToken.token_hash)).all()
    assert token not in hashes and len(hashes) == 1 and len(hashes[0]) == 64


def add_round(settings, study: str, name: str) -> None:
    with session_scope(settings) as session:
        session.add(m.RatingRound(name=name, study_id=crud.get_study(session, study).id))


def test_rating_round_answers_never_name_a_study_the_key_cannot_see(
    client: TestClient, settings, admin: dict, study: str
) -> None:
    """Round names are unique per study: a key of study `other` creating a round named as one of
    `pilot`'s is not told the name is taken, and no rating-round answer to it (errors included)
    names `pilot` or is told apart from the answer for a name no study has."""
    r = client.post("/api/studies", json={"name": "other", "scenes": ["dining"]}, headers=admin)
    assert r.status_code == 201, r.text
    add_round(settings, study, "round-1")
    with session_scope(settings) as session:
        other = bearer(crud.create_api_key(session, "other only", ["other"]))
        pilot = bearer(crud.create_api_key(session, "pilot only", [study]))

    # Creating: past the name check to the model check (this study has no model yet), no 409.
    r = client.post("/api/studies/other/rating-rounds", json={"name": "round-1"}, headers=other)
    assert r.status_code == 404 and "'other' has no active model" in r.text, r.text
    answers = {
        "results by name": client.get("/api/rating-rounds/round-1/results", headers=other),
        "results as csv": client.get("/api/rating-rounds/round-1/results?format=csv", headers=other),
        "results in its study": client.get("/api/studies/other/rating-rounds/round-1/results", headers=other),
        "results in pilot": client.get(f"/api/studies/{study}/rating-rounds/round-1/results", headers=other),
        "rounds of pilot": client.get(f"/api/studies/{study}/rating-rounds", headers=other),
        "create in pilot": client.post(f"/api/studies/{study}/rating-rounds", json={"name": "round-1"}, headers=other),
    }
    unknown = {
        "results by name": client.get("/api/rating-rounds/nosuch/results", headers=other),
        "results as csv": client.get("/api/rating-rounds/nosuch/results?format=csv", headers=other),
        "results in its study": client.get("/api/studies/other/rating-rounds/nosuch/results", headers=other),
        "results in pilot": client.get("/api/studies/nosuch/rating-rounds/round-1/results", headers=other),
        "rounds of pilot": client.get("/api/studies/nosuch/rating-rounds", headers=other),
        "create in pilot": client.post("/api/studies/nosuch/rating-rounds", json={"name": "round-1"}, headers=other),
    }

    def same(text: str) -> str:  # the names the caller sent, as one
        return text.replace("round-1", "NAME").replace(study, "NAME").replace("nosuch", "NAME")

    for what, answer in answers.items():
        assert answer.status_code == 404 and same(answer.text) == same(unknown[what].text), (what, answer.text)
        echoed = f"no study named '{study}'" if what.endswith("pilot") else ""  # the name in the caller's path
        assert study not in answer.text.replace(echoed, ""), (what, answer.text)
    assert client.get("/api/studies/other/rating-rounds", headers=other).json() == []

    # Both studies with a round-1: each key reaches its own by name alone; only a key that sees
    # both is asked to name the study, and told which of its studies have one.
    add_round(settings, "other", "round-1")
    mine = client.get("/api/rating-rounds/round-1/results", headers=other)
    assert mine.status_code == 200 and mine.json()["round"] == "round-1" and "pilot" not in mine.text
    assert client.get("/api/rating-rounds/round-1/results", headers=pilot).status_code == 200
    [listed] = client.get("/api/studies/other/rating-rounds", headers=other).json()
    assert listed["study"] == "other" and "pilot" not in str(listed)
    both = client.get("/api/rating-rounds/round-1/results", headers=admin)
    assert both.status_code == 409, both.text
    assert both.json()["detail"] == "the studies other, pilot each have a rating round named 'round-1': name the study"
    assert client.get("/api/studies/other/rating-rounds/round-1/results", headers=admin).status_code == 200
    again = client.post("/api/studies/other/rating-rounds", json={"name": "round-1"}, headers=other)
    assert again.status_code == 409 and again.json()["detail"] == "study 'other' already has a rating round named 'round-1'"
