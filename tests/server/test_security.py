"""Secrets and the edges of the API: token strength and storage, constant-time comparison,
tokens never leaking (tables, exports, logs, error messages), the enrolment rate limit, the
request body cap and CORS."""

from __future__ import annotations

import hmac
import json
import logging
import re
import threading
import time

import httpx
import pytest
import uvicorn
from fastapi.testclient import TestClient
from sqlalchemy import inspect, select, text

from server import crud, security
from server import models as m
from server.config import Settings
from server.db import engine_for, session_factory, session_scope
from server.main import create_app
from server.ratelimit import DatabaseLimiter
from tests.kit.api import LiveServer, bearer
from tests.server.test_auth import make_rater
from tests.server.test_participant_api import full_placements

TOKEN_PATTERN = re.compile(r"ts[pkr]_[A-Za-z0-9_-]{20,}")


def everything_stored(database_url: str) -> str:
    """Every value of every table, as text."""
    engine = engine_for(database_url)
    with engine.connect() as conn:
        dumps = []
        for table in inspect(conn).get_table_names():
            dumps.extend(repr(tuple(row)) for row in conn.execute(text(f"SELECT * FROM {table}")))
    return "\n".join(dumps)


def a_study_in_use(client: TestClient, settings: Settings, admin: dict, study: str) -> list[str]:
    """Participants who enrolled (one twice), saved, submitted, failed auth; a rater; a second
    researcher key. Returns every secret handed out."""
    secrets = [admin["Authorization"].split()[1]]
    for external_id in ["alice", "bob", "alice", None]:
        held = secrets[1] if external_id == "alice" and len(secrets) > 1 else None
        r = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "external_id": external_id, "resume_token": held})
        secrets.append(r.json()["token"])
    headers = bearer(secrets[1])
    client.put(
        "/api/participant/scenes/abstract_1/draft", json={"seq": 1, "placements": full_placements("abstract_1")}, headers=headers
    )
    client.post(
        "/api/participant/scenes/abstract_1/submit", json={"seq": 2, "placements": full_placements("abstract_1")}, headers=headers
    )
    client.get("/api/participant/me", headers=bearer(secrets[1] + "x"))
    secrets.append(make_rater(settings)[2])
    with session_scope(settings) as session:
        secrets.append(crud.create_api_key(session, "second"))
    return secrets


# --- tokens ---------------------------------------------------------------------------------


def test_secrets_carry_at_least_128_random_bits_and_never_repeat() -> None:
    for prefix in ("tsp_", "tsk_", "tsr_"):
        tokens = {security.new_secret(prefix) for _ in range(2000)}
        assert len(tokens) == 2000
        for token in tokens:
            random_part = token.removeprefix(prefix)
            assert len(random_part) * 6 >= 128 and re.fullmatch(r"[A-Za-z0-9_-]+", random_part)
    assert security.TOKEN_BYTES * 8 >= 128


def test_no_secret_is_stored_in_any_table(client: TestClient, settings: Settings, admin: dict, study: str) -> None:
    secrets = a_study_in_use(client, settings, admin, study)
    stored = everything_stored(settings.database_url)
    for secret in secrets:
        assert secret not in stored
        assert security.hash_secret(secret) in stored  # what is stored is the hash


@pytest.mark.parametrize("credential", ["participant", "researcher", "rater"])
def test_every_credential_check_ends_in_a_constant_time_comparison(
    client: TestClient, settings: Settings, admin: dict, study: str, monkeypatch: pytest.MonkeyPatch, credential: str
) -> None:
    calls = []
    real_compare = hmac.compare_digest

    def recording_compare(a, b) -> bool:
        calls.append((a, b))
        return real_compare(a, b)

    token = {
        "participant": lambda: client.post(f"/api/studies/{study}/enrol", json={"consent": True}).json()["token"],
        "researcher": lambda: admin["Authorization"].split()[1],
        "rater": lambda: make_rater(settings)[2],
    }[credential]()
    url = {"participant": "/api/participant/me", "researcher": "/api/studies", "rater": "/api/rater/items"}[credential]
    monkeypatch.setattr(security.hmac, "compare_digest", recording_compare)
    assert client.get(url, headers=bearer(token)).status_code == 200
    assert calls and all(len(a) == len(b) == 64 for a, b in calls)  # digests compared, not raw input


# --- leaks ------------------------------------------------------------------------------------


def test_no_token_in_exports(client: TestClient, settings: Settings, admin: dict, study: str) -> None:
    secrets = a_study_in_use(client, settings, admin, study)
    for fmt in ("json", "csv"):
        body = client.get(f"/api/studies/{study}/export?format={fmt}", headers=admin).text
        assert "alice" in body  # the export is not empty
        assert not TOKEN_PATTERN.search(body)
        for secret in secrets:
            assert secret not in body and security.hash_secret(secret) not in body
    listing = client.get(f"/api/studies/{study}/participants", headers=admin).text
    assert not TOKEN_PATTERN.search(listing)


def test_no_token_in_error_messages(client: TestClient, admin: dict, study: str) -> None:
    token = client.post(f"/api/studies/{study}/enrol", json={"consent": True}).json()["token"]
    answers = [
        client.get("/api/participant/me", headers=bearer(token + "x")),  # unknown token
        client.get("/api/studies", headers=bearer(token)),  # participant token as a researcher key
        client.post(f"/api/studies/{study}/enrol", json={"consent": True, "external_id": token * 10}),  # too long
        client.post(f"/api/studies/{study}/enrol", json={"consent": True, token: 1}),  # unknown field named like it
        client.put(
            "/api/participant/scenes/abstract_1/draft",
            json={"seq": 1, "placements": [{"object": token, "x": 0, "y": 0}]},
            headers=bearer(token),
        ),
        client.put("/api/participant/scenes/abstract_1/draft", content=token, headers=bearer(token)),  # not JSON
        client.get(f"/api/studies/{token}", headers=admin),
    ]
    for r in answers:
        assert 400 <= r.status_code < 500, r.text
        assert token not in r.text and token[4:] not in r.text, r.text


class LoggingServer(LiveServer):
    """LiveServer with uvicorn's access and error logs on and left to propagate to caplog."""

    def __init__(self, settings: Settings) -> None:
        config = uvicorn.Config(
            create_app(settings), host="127.0.0.1", port=0, log_config=None, log_level="debug", access_log=True
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 60  # as LiveServer: slow to start on a busy machine
        while not self.server.started:
            assert time.monotonic() < deadline and self.thread.is_alive(), "uvicorn did not start"
            time.sleep(0.01)
        self.url = f"http://127.0.0.1:{self.server.servers[0].sockets[0].getsockname()[1]}"


def test_no_token_in_any_log_line(settings: Settings, admin: dict, caplog: pytest.LogCaptureFixture) -> None:
    """A whole session over a real uvicorn server with its access log on, at DEBUG everywhere."""
    caplog.set_level(logging.DEBUG)
    server = LoggingServer(settings)
    try:
        with httpx.Client(base_url=server.url, timeout=30) as http:
            http.post("/api/studies", json={"name": "logged", "scenes": ["abstract_1"]}, headers=admin)
            token = http.post("/api/studies/logged/enrol", json={"consent": True, "external_id": "carol"}).json()["token"]
            headers = bearer(token)
            http.get("/api/participant/scenes/next", headers=headers)
            http.put(
                "/api/participant/scenes/abstract_1/draft",
                json={"seq": 1, "placements": full_placements("abstract_1")},
                headers=headers,
            )
            http.put(
                "/api/participant/scenes/abstract_1/draft",
                json={"seq": 2, "placements": [{"object": "nope", "x": 0, "y": 0}]},
                headers=headers,
            )
            http.post(
                "/api/participant/scenes/abstract_1/submit",
                json={"seq": 3, "placements": full_placements("abstract_1")},
                headers=headers,
            )
            http.post("/api/participant/finish", headers=headers)
            http.get("/api/participant/me", headers=bearer(token + "x"))
            http.post("/study/logged/handoff", headers=headers)
            http.get("/api/studies/logged/export", headers=admin)
    finally:
        server.stop()
    logged = "\n".join(f"{r.name} {r.getMessage()} {r.args!r}" for r in caplog.records)
    assert "POST /api/studies/logged/enrol" in logged  # the access log was captured
    for secret in (token, admin["Authorization"].split()[1]):
        assert secret not in logged and secret[4:] not in logged


# --- the edges --------------------------------------------------------------------------------


def test_enrolment_is_rate_limited_per_client_address(settings: Settings, study: str) -> None:
    limited = settings.model_copy(update={"enrol_rate_per_minute": 5})
    app = create_app(limited)
    with TestClient(app, client=("203.0.113.7", 5000)) as first, TestClient(app, client=("203.0.113.8", 5000)) as second:
        answers = [first.post(f"/api/studies/{study}/enrol", json={"consent": True}).status_code for _ in range(7)]
        assert answers == [201] * 5 + [429] * 2
        refused = first.post(f"/api/studies/{study}/enrol", json={"consent": True})
        assert refused.headers["retry-after"] == "60" and "too many enrolments" in refused.json()["detail"]
        assert second.post(f"/api/studies/{study}/enrol", json={"consent": True}).status_code == 201  # another address
        assert first.get("/healthz").status_code == 200  # only enrolment is limited


def test_the_rate_limit_is_shared_by_processes_slides_and_forgets_old_minutes(settings: Settings) -> None:
    sessions = session_factory(settings)
    one, two = DatabaseLimiter(sessions, per_minute=2), DatabaseLimiter(sessions, per_minute=2)  # two processes or hosts
    start = 600 * 60.0  # the start of minute 600
    assert [one.allow("a", now=start), two.allow("a", now=start + 1), one.allow("a", now=start + 2)] == [True, True, False]
    assert two.allow("b", now=start + 3)  # another address has a count of its own
    assert not one.allow("a", now=start + 61)  # 3 attempts, 59/60 of that minute still in the window, + this one
    assert one.allow("a", now=start + 179)  # 1/60 of minute 601's one attempt, + this one
    with sessions() as session:
        rows = session.execute(select(m.RateCount.key, m.RateCount.minute)).all()
    assert min(minute for _, minute in rows) == 601  # minute 600 is forgotten
    assert all(len(key) == 64 and "a" != key for key, _ in rows)  # addresses are stored only as hashes


def test_bodies_over_the_cap_are_413_announced_or_streamed(client: TestClient, settings: Settings, study: str) -> None:
    token = client.post(f"/api/studies/{study}/enrol", json={"consent": True}).json()["token"]
    url, headers = "/api/participant/scenes/abstract_1/draft", {**bearer(token), "Content-Type": "application/json"}
    big = b'{"seq": 1, "placements": [' + b" " * settings.max_body_bytes + b"]}"
    announced = client.put(url, content=big, headers=headers)
    assert announced.status_code == 413 and "limit" in announced.json()["detail"]

    def chunks():  # no Content-Length: the cap must count what arrives
        for i in range(0, len(big), 16384):
            yield big[i : i + 16384]

    streamed = client.put(url, content=chunks(), headers=headers)
    assert streamed.status_code == 413
    assert client.get("/api/participant/scenes/abstract_1", headers=bearer(token)).json()["arrangement"]["seq"] == 0
    small = client.put(url, json={"seq": 1, "placements": []}, headers=bearer(token))
    assert small.status_code == 200


def test_only_a_researcher_key_may_import_a_dataset_over_the_body_cap(settings: Settings, admin: dict) -> None:
    cap = 2048
    with TestClient(create_app(settings.model_copy(update={"max_body_bytes": cap}))) as client:
        assert client.post("/api/studies", json={"name": "src", "scenes": ["dining"]}, headers=admin).status_code == 201
        token = ""
        for _ in range(3):
            token = client.post("/api/studies/src/enrol", json={"consent": True}).json()["token"]
        dataset = client.get("/api/studies/src/export", headers=admin).json()
        for i, participant in enumerate(dataset["participants"]):
            participant["id"] = f"p_elsewhere{i:03d}"  # as if from another server
        body = json.dumps(dataset).encode()
        assert len(body) > cap
        headers = {"Content-Type": "application/json"}
        for credential in ({}, bearer(token), bearer("tsk_not_a_key")):  # read no further than the cap
            refused = client.post("/api/studies/copy/import", content=body, headers={**headers, **credential})
            assert refused.status_code == 413 and f"limit of {cap} bytes" in refused.json()["detail"]
        assert client.post("/api/studies/src/enrol", content=b" " * (cap + 1), headers={**headers, **admin}).status_code == 413
        imported = client.post("/api/studies/copy/import", content=body, headers={**headers, **admin})
        assert imported.status_code == 201, imported.text
        assert imported.json()["participants"] == 3


def test_cors_is_closed_by_default_and_open_only_to_listed_origins(settings: Settings) -> None:
    preflight = {
        "Origin": "https://evil.example",
        "Access-Control-Request-Method": "PUT",
        "Access-Control-Request-Headers": "authorization",
    }
    with TestClient(create_app(settings)) as closed:
        assert "access-control-allow-origin" not in closed.options("/api/participant/me", headers=preflight).headers
        assert "access-control-allow-origin" not in closed.get("/healthz", headers={"Origin": "https://evil.example"}).headers
    opened = settings.model_copy(update={"cors_origins": ["https://lab.example"]})
    with TestClient(create_app(opened)) as lab:
        allowed = lab.options("/api/participant/me", headers={**preflight, "Origin": "https://lab.example"})
        assert allowed.headers.get("access-control-allow-origin") == "https://lab.example"
        assert "access-control-allow-origin" not in lab.get("/healthz", headers={"Origin": "https://evil.example"}).headers
