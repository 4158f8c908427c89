"""The public routes pay their rate limit before their body is read or validated, per client
address and counted in the database, so one limit holds for every process on it."""

from __future__ import annotations

import json

from fastapi.testclient import TestClient

from server.config import Settings
from server.main import create_app
from tests.kit.api import bearer

# 22,000 unknown keys: the body that was answered with 22,000 errors (2 MB) by every public route
JUNK = json.dumps({"consent": True, **{f"k{i}": 0 for i in range(22_000)}}, separators=(",", ":")).encode()
JSON = {"Content-Type": "application/json"}
PUBLIC = [
    ("POST", "/api/handoff/redeem", {}),
    ("PUT", "/api/participant/scenes/abstract_1/draft", bearer("tsp_made_up_token_of_no_one_at_all")),
    ("POST", "/api/participant/scenes/abstract_1/submit", bearer("tsp_made_up_token_of_no_one_at_all")),
    ("POST", "/predict", bearer("tsk_made_up_key_of_no_one_at_all")),
]


def test_malformed_requests_to_public_routes_are_refused_before_the_body_is_read(settings: Settings, study: str) -> None:
    limited = settings.model_copy(update={"invalid_rate_per_minute": 7})
    app = create_app(limited)
    with TestClient(app, client=("203.0.113.20", 5000)) as attacker, TestClient(app, client=("203.0.113.21", 5000)) as other:
        for method, url, credential in PUBLIC:
            answers = [attacker.request(method, url, content=JUNK, headers={**JSON, **credential}) for _ in range(2)]
            assert all(a.status_code == 422 and len(a.content) <= 64 * 1024 for a in answers), url
        # 8 malformed requests, over the limit of 7: refused before the body is read, on every
        # public route; a body over the cap would be a 413 if it were read
        over_cap = b" " * (limited.max_body_bytes + 1)
        for method, url, credential in PUBLIC:
            refused = attacker.request(method, url, content=over_cap, headers={**JSON, **credential})
            assert refused.status_code == 429 and refused.headers["retry-after"] == "60", url
            assert "too many malformed requests" in refused.json()["detail"]
        # well-formed requests of another address are untouched; the limited address still reaches other routes
        token = other.post(f"/api/studies/{study}/enrol", json={"consent": True}).json()["token"]
        saved = other.put("/api/participant/scenes/abstract_1/draft", json={"seq": 1, "placements": []}, headers=bearer(token))
        assert saved.status_code == 200
        assert other.post("/api/handoff/redeem", json={"kind": "participant", "ticket": "made-up"}).status_code == 404
        assert attacker.get("/healthz").status_code == 200


def test_unknown_tickets_and_tokens_do_not_count_as_malformed(settings: Settings, study: str) -> None:
    """The 3D app redeems every ticket a browser brings, strangers' too: a well-formed request that
    fails (404, 401) never counts, or a flood of made-up tickets would lock out its address."""
    app = create_app(settings.model_copy(update={"invalid_rate_per_minute": 2}))
    with TestClient(app, client=("203.0.113.22", 5000)) as ui:
        for _ in range(10):
            assert ui.post("/api/handoff/redeem", json={"kind": "participant", "ticket": "made-up"}).status_code == 404
            stranger = bearer("tsp_made_up_token_of_no_one_at_all")
            saved = ui.put("/api/participant/scenes/abstract_1/draft", json={"seq": 1, "placements": []}, headers=stranger)
            assert saved.status_code == 401


def test_the_limit_is_counted_in_the_database_for_every_process(settings: Settings, study: str) -> None:
    limited = settings.model_copy(update={"invalid_rate_per_minute": 3})
    one, two = create_app(limited), create_app(limited)  # two processes or hosts on one database
    with TestClient(one, client=("203.0.113.23", 5000)) as first, TestClient(two, client=("203.0.113.23", 5000)) as second:
        for _ in range(4):
            assert first.post("/api/handoff/redeem", content=JUNK, headers=JSON).status_code == 422
        assert first.post("/api/handoff/redeem", content=JUNK, headers=JSON).status_code == 429
        # the second process learns the count with the first malformed request it answers
        assert second.post("/api/handoff/redeem", content=JUNK, headers=JSON).status_code == 422
        assert second.post("/predict", content=JUNK, headers=JSON).status_code == 429


def test_enrolment_pays_its_limit_before_validation(settings: Settings, study: str) -> None:
    app = create_app(settings.model_copy(update={"enrol_rate_per_minute": 2}))
    with TestClient(app, client=("203.0.113.24", 5000)) as client:
        answers = [client.post(f"/api/studies/{study}/enrol", content=JUNK, headers=JSON) for _ in range(3)]
        assert [a.status_code for a in answers] == [422, 422, 429]
        assert len(answers[0].content) <= 64 * 1024 and "22000 fields not in the schema" in answers[0].text
        assert "too many enrolments" in answers[2].json()["detail"]
