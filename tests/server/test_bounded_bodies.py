"""Request bodies bounded by shape, not only by bytes: a junk dataset import of 60 MB against a
real server process is answered with a few errors while the server keeps serving and its memory
stays bounded; every 422 names at most a few errors; the larger import cap is only for a key
allowed on the study."""

from __future__ import annotations

import json
import threading
import time

import httpx
import psutil
import pytest
from fastapi.testclient import TestClient

from server import crud
from server.config import Settings
from server.db import session_scope
from server.errors import MAX_ERRORS
from server.main import create_app
from server.schemas import MAX_IMPORT_PARTICIPANTS, MAX_OBJECTS, DatasetIn
from tests.kit.api import bearer
from tests.kit.harness import ServerProcess

MB = 1024 * 1024
ANSWER_BOUND = 64 * 1024
MEMORY_BOUND = 500 * MB
HEALTH_BOUND = 5.0  # seconds: generous on 2 shared cores; typical figures are in docs/reliability.md


def junk_bodies(size: int) -> dict[str, bytes]:
    """Bodies of about `size` bytes an attacker with a key would send."""
    head = b'{"study": {"name": "junk", "scenes": ["dining"]}, "scenes": [], "participants": ['
    participant = b'{"id": "a", "arrangements": []}, '
    placement = b'{"object": "a"}, '
    return {
        "zeros": b'{"participants": [' + b"0, " * (size // 3) + b"0]}",
        "participants": head + participant * (size // len(participant)) + b'{"id": "b", "arrangements": []}]}',
        "unknown keys": head
        + b'{"id": "a", "arrangements": [], '
        + b", ".join(b'"k%d": 0' % i for i in range(size // 14))
        + b"}]}",
        "placements": head
        + b'{"id": "a", "arrangements": [{"scene": "dining", "placements": ['
        + placement * (size // len(placement))
        + b'{"object": "b"}]}]}]}',
        "nesting": b'{"participants": [], "x": ' + b"[" * (size // 2) + b"]" * (size // 2) + b"}",
        "scene ids": b'{"study": {"name": "junk", "scenes": ['
        + b'"a", ' * (size // 5)
        + b'"a"]}, "scenes": [], "participants": []}',
    }


def resident(process: psutil.Process) -> int:
    """The resident memory of a server process and its children (the import's shape checker)."""
    total = process.memory_info().rss
    for child in process.children(recursive=True):
        try:
            total += child.memory_info().rss
        except psutil.NoSuchProcess:
            pass
    return total


class Sampler(threading.Thread):
    """While the import runs: the resident memory of the server and its children, and /healthz
    answered over a connection of its own."""

    def __init__(self, server: ServerProcess) -> None:
        super().__init__(daemon=True)
        self.process = psutil.Process(server.pid)
        self.url = server.url
        self.peak_rss, self.stop = 0, threading.Event()
        self.health: list[tuple[int, float]] = []  # (status, seconds) of each /healthz

    def run(self) -> None:
        with httpx.Client(timeout=30) as client:
            while not self.stop.is_set():
                self.peak_rss = max(self.peak_rss, resident(self.process))
                began = time.perf_counter()
                status = client.get(f"{self.url}/healthz").status_code
                self.health.append((status, time.perf_counter() - began))
                self.stop.wait(0.05)


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_60_mb_junk_import_is_answered_small_while_the_server_serves(settings: Settings, researcher_key: str) -> None:
    server = ServerProcess(settings.database_url).start()
    try:
        with httpx.Client(base_url=server.url, timeout=60) as client:
            for kind, body in junk_bodies(60 * MB).items():
                baseline = resident(psutil.Process(server.pid))
                sampler = Sampler(server)
                sampler.start()
                began = time.perf_counter()
                answer = client.post(
                    "/api/studies/junk/import",
                    content=body,
                    headers={**bearer(researcher_key), "Content-Type": "application/json"},
                )
                took = time.perf_counter() - began
                sampler.stop.set()
                sampler.join()
                print(
                    f"{kind}: {len(body) / MB:.0f} MB answered {answer.status_code} in {took:.2f} s with "
                    f"{len(answer.content)} bytes; memory +{(sampler.peak_rss - baseline) / MB:.0f} MB; "
                    f"/healthz max {max(t for _, t in sampler.health):.3f} s over {len(sampler.health)}"
                )
                assert answer.status_code == 422, (kind, answer.text[:500])
                assert len(answer.content) <= ANSWER_BOUND, kind
                assert 1 <= len(answer.json()["detail"]) <= MAX_ERRORS, kind
                assert sampler.peak_rss - baseline < MEMORY_BOUND, (kind, sampler.peak_rss - baseline)
                assert sampler.health and all(status == 200 for status, _ in sampler.health), kind
                assert max(t for _, t in sampler.health) < HEALTH_BOUND, (kind, sampler.health)
            assert client.get("/api/studies", headers=bearer(researcher_key)).json() == []  # nothing stored
    finally:
        server.stop()


def test_the_shape_check_names_where_the_body_breaks(client: TestClient, admin: dict) -> None:
    headers = {**admin, "Content-Type": "application/json"}
    bodies = junk_bodies(1_000_000)  # under the import cap of an admin key
    expected = {
        "zeros": ["body"],  # no study: the first thing missing
        "participants": ["body", "participants"],
        "unknown keys": ["body", "participants", 0],
        "placements": ["body", "participants", 0, "arrangements", 0, "placements"],
        "nesting": ["body"],
        "scene ids": ["body", "study", "scenes"],
    }
    assert bodies.keys() == expected.keys()
    for kind, body in bodies.items():
        answer = client.post("/api/studies/junk/import", content=body, headers=headers)
        assert answer.status_code == 422, kind
        assert answer.json()["detail"][0]["loc"] == expected[kind], (kind, answer.json())
    too_many = client.post("/api/studies/junk/import", content=bodies["placements"], headers=headers)
    assert "length <= %d" % MAX_OBJECTS in too_many.json()["detail"][0]["msg"]
    assert DatasetIn.model_fields["participants"].metadata[0].max_length == MAX_IMPORT_PARTICIPANTS


def test_every_422_names_at_most_a_few_errors_and_counts_them(client: TestClient, admin: dict, study: str) -> None:
    unknown = {f"k{i}": 0 for i in range(22_000)}  # about 236 KB
    body = json.dumps({"consent": True, **unknown}, separators=(",", ":")).encode()
    assert len(body) <= 256 * 1024
    token = client.post(f"/api/studies/{study}/enrol", json={"consent": True}).json()["token"]
    calls = [
        ("POST", f"/api/studies/{study}/enrol", {}),
        ("POST", "/api/handoff/redeem", {}),
        ("PUT", "/api/participant/scenes/abstract_1/draft", bearer(token)),
        ("PUT", "/api/participant/scenes/abstract_1/draft", bearer("tsp_made_up_token_of_no_one_at_all")),
        ("POST", "/predict", bearer("tsk_made_up_key_of_no_one_at_all")),
        ("POST", "/api/studies", admin),
        ("POST", "/api/studies/copy/import", admin),
    ]
    for method, url, credential in calls:
        answer = client.request(method, url, content=body, headers={**credential, "Content-Type": "application/json"})
        assert answer.status_code == 422, (url, answer.status_code)
        assert len(answer.content) <= ANSWER_BOUND, url
        detail = answer.json()["detail"]
        assert 1 <= len(detail) <= MAX_ERRORS and answer.json()["errors"] >= len(detail), url
    enrol = client.post(f"/api/studies/{study}/enrol", content=body, headers={"Content-Type": "application/json"})
    assert enrol.json()["detail"][0]["msg"].startswith("Value error, 22000 fields not in the schema, e.g. 'k0'")
    nested = {"seq": 1, "placements": [{"object": "o", "x": 0, "y": 0, **{f"k{j}": 0 for j in range(300)}} for _ in range(64)]}
    answer = client.put("/api/participant/scenes/abstract_1/draft", json=nested, headers=bearer(token))
    assert answer.status_code == 422 and "19200 fields not in the schema" in answer.json()["detail"][0]["msg"]
    wrong = {"seq": 1, "placements": [{"object": f"o{i}", "x": "left", "y": "up"} for i in range(64)]}
    answer = client.put("/api/participant/scenes/abstract_1/draft", json=wrong, headers=bearer(token))
    assert len(answer.json()["detail"]) == MAX_ERRORS and answer.json()["errors"] == 128  # x and y of each


def test_the_import_cap_is_lifted_only_for_a_key_allowed_on_that_study(settings: Settings, admin: dict) -> None:
    cap = 2048
    with TestClient(create_app(settings.model_copy(update={"max_body_bytes": cap}))) as client:
        for name in ("ours", "theirs"):
            assert client.post("/api/studies", json={"name": name, "scenes": ["dining"]}, headers=admin).status_code == 201
        with session_scope(settings) as session:
            ours = crud.create_api_key(session, "collaborator", studies=["ours", "copy"])
        body = json.dumps({"participants": [], "pad": "x" * (2 * cap)}).encode()
        headers = {"Content-Type": "application/json"}
        for study in ("theirs", "elsewhere"):  # a live key, but not of that study: the small cap
            refused = client.post(f"/api/studies/{study}/import", content=body, headers={**headers, **bearer(ours)})
            assert refused.status_code == 413 and f"limit of {cap} bytes" in refused.json()["detail"]
        allowed = client.post("/api/studies/copy/import", content=body, headers={**headers, **bearer(ours)})
        assert allowed.status_code == 422  # read and checked: the junk field is named
        assert allowed.json()["detail"][0]["loc"] == ["body"] and "pad" in allowed.json()["detail"][0]["msg"]
