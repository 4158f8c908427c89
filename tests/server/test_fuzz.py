"""Fuzzing the REST API with schemathesis against the app's own OpenAPI schema.

Every operation in app.openapi() gets generated requests (valid and invalid bodies, query and path
parameters), sent in-process to the ASGI app on SQLite and on PostgreSQL. The credentials are set
up so that the requests reach deep code, not just the 401 at the door: researcher operations carry
a researcher key, participant operations a freshly enrolled participant's token, and most path
parameters are replaced by the names of a study, scene and participant that exist.

Checks on every response: no 5xx, the status code is documented for the operation, and the body
and content type match the documented schema. At the end the number of requests sent is checked
(>= 1000 over all operations), so a silently shrinking run fails too.

TIDYSIM_FUZZ_EXAMPLES=500 raises the examples per operation for an exploratory run.
"""

from __future__ import annotations

import os
import tempfile
from collections import Counter
from collections.abc import Iterator

import pytest
import schemathesis
from hypothesis import HealthCheck
from hypothesis import settings as hypothesis_settings
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from server import crud
from server.config import Settings
from server.db import engine_for, session_scope
from tests.conftest import bearer

EXAMPLES_PER_OPERATION = int(os.environ.get("TIDYSIM_FUZZ_EXAMPLES", "45"))
# PostgreSQL runs the same operations with fewer examples: the point there is the driver's own
# rejections (e.g. NUL bytes in text), not a second pass over the same logic.
POSTGRES_SHARE = 0.4
MIN_REQUESTS_TOTAL = 1000
REAL_PATH_VALUES_SHARE = 3  # of every 4 cases get real study/scene/participant names
CHECKS = [schemathesis.checks.not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


def _schema_source() -> dict:
    """The app's OpenAPI document. It does not depend on the database, so a throwaway one serves."""
    from server.main import create_app

    folder = tempfile.mkdtemp(prefix="tidysim-fuzz-schema-")
    url = f"sqlite:///{folder}/schema.db"
    document = create_app(Settings(database_url=url, data_dir=folder, auto_upgrade=True)).openapi()
    engine_for(url).dispose()
    return document


schema = schemathesis.openapi.from_dict(_schema_source())
schema.config.generation.update(max_examples=EXAMPLES_PER_OPERATION, allow_x00=True, deterministic=True)

requests_sent: Counter[tuple[str, str]] = Counter()


class FuzzWorld:
    """The real objects that generated requests are pointed at, refreshed per case."""

    def __init__(self, settings: Settings, researcher_key: str, study: str) -> None:
        self.settings, self.researcher_key, self.study = settings, researcher_key, study
        self.participant_id = "p_000000000000"
        self.cases = 0

    def fresh_participant_token(self) -> str:
        """A new participant of the study (reopened first: the fuzzer may have closed it)."""
        with session_scope(self.settings) as session:
            study = crud.get_study(session, self.study)
            study.status = "open"
            participant, token, _ = crud.enrol(session, study, external_id=None)
            self.participant_id = participant.public_id
        return token

    def aim(self, case: schemathesis.Case) -> None:
        """Point path parameters at real objects most of the time and set the right credentials."""
        self.cases += 1
        if case.path_parameters and self.cases % 4 < REAL_PATH_VALUES_SHARE:
            real = {"study": self.study, "scene": ["abstract_1", "dining"][self.cases % 2], "participant_id": self.participant_id}
            for name in case.path_parameters:
                if name in real:
                    case.path_parameters[name] = real[name]
        tags = case.operation.tags or []
        headers = dict(case.headers or {})
        if "researcher" in tags:
            headers["Authorization"] = bearer(self.researcher_key)["Authorization"]
        elif "participant" in tags and "{study}" not in case.operation.path:  # enrol needs no token
            headers["Authorization"] = bearer(self.fresh_participant_token())["Authorization"]
        case.headers = headers


@pytest.fixture
def world(settings: Settings, researcher_key: str, study: str) -> FuzzWorld:
    fuzz_world = FuzzWorld(settings, researcher_key, study)
    fuzz_world.fresh_participant_token()  # so participant_id names a real participant from the start
    return fuzz_world


@pytest.fixture
def asgi_app(client):  # noqa: ANN001, ANN201
    """The app behind the `client` fixture (its database is the one `world` writes to)."""
    return client.app


@pytest.fixture
def examples_budget(db_url: str) -> Iterator[None]:
    if db_url.startswith("postgresql"):
        schema.config.generation.update(max_examples=max(10, int(EXAMPLES_PER_OPERATION * POSTGRES_SHARE)))
    yield
    schema.config.generation.update(max_examples=EXAMPLES_PER_OPERATION)


@schema.parametrize()
@hypothesis_settings(deadline=None, suppress_health_check=list(HealthCheck), database=None)
def test_api_conforms_to_its_schema(case: schemathesis.Case, world: FuzzWorld, asgi_app, db_url: str, examples_budget) -> None:  # noqa: ANN001
    world.aim(case)
    requests_sent[(db_url.split(":")[0], case.operation.label)] += 1
    case.call_and_validate(app=asgi_app, checks=CHECKS)


def test_fuzzing_sent_enough_requests_to_every_operation() -> None:
    """Runs after the fuzz tests (same module, later in the file)."""
    if not requests_sent:
        pytest.skip("the fuzz tests were deselected")
    operations = {op.label for op in (result.ok() for result in schema.get_all_operations())}
    reached = {label for (_, label) in requests_sent}
    assert operations <= reached, f"operations never fuzzed: {sorted(operations - reached)}"
    total = sum(requests_sent.values())
    print(f"\nfuzzing: {total} requests over {len(operations)} operations x {len({b for b, _ in requests_sent})} databases")
    assert total >= MIN_REQUESTS_TOTAL, f"only {total} requests were generated"


# --- regressions: bugs the fuzzer found, kept as plain tests ----------------------------------


def test_timestamps_carry_their_time_zone_on_every_database(client, admin: dict, study: str) -> None:  # noqa: ANN001
    """SQLite drops the zone of a stored datetime; answers said "2026-01-01T10:00:00" (not an
    RFC 3339 date-time, and different from PostgreSQL's) until the column type restored UTC."""
    from datetime import datetime

    client.post(f"/api/studies/{study}/enrol", json={"consent": True})
    created = client.get(f"/api/studies/{study}", headers=admin).json()["created_at"]
    started = client.get(f"/api/studies/{study}/participants", headers=admin).json()[0]["started_at"]
    exported = client.get(f"/api/studies/{study}/export", headers=admin).json()["participants"][0]["started_at"]
    for stamp in (created, started, exported):
        assert datetime.fromisoformat(stamp).utcoffset() is not None, stamp


def _dataset(study_fields: dict) -> dict:
    from sim_scenes.catalog import get_scene

    scenes = [get_scene("dining").model_dump(mode="json")]
    return {"format": "tidysim-dataset", "version": 1, "study": {"name": "x", **study_fields}, "scenes": scenes, "participants": []}


@pytest.mark.parametrize(
    ("study_fields", "field"),
    [({"scenes": []}, "scenes"), ({"scenes": ["dining"], "title": "t" * 300}, "title"),
     ({"scenes": ["not_in_the_file"]}, "scenes")],  # fmt: skip
)
def test_import_of_an_invalid_study_is_422_naming_the_field(client, admin: dict, study_fields: dict, field: str) -> None:  # noqa: ANN001
    """The first two were 500s: the importer built its StudyIn without handling a refusal."""
    response = client.post("/api/studies/imported/import", json=_dataset(study_fields), headers=admin)
    assert response.status_code == 422, response.text
    assert any(field in map(str, e["loc"]) or field in e["msg"] for e in response.json()["detail"]), response.text
    assert client.get("/api/studies/imported", headers=admin).status_code == 404  # nothing stored
