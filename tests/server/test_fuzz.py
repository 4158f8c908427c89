"""Fuzzing the REST API with schemathesis against the app's own OpenAPI schema.

Every operation in app.openapi() gets generated requests (valid and invalid bodies, query and path
parameters), sent in-process to the ASGI app on SQLite and on PostgreSQL. The world the requests
land in is real, so they reach deep code rather than the 401 or 404 at the door:

- a study imported from simulated participants (submitted arrangements), with a fitted
  Mean-Position model version that is active, so /predict and /api/studies/*/models* answer;
- the credential that tests/server/access.py names for the operation: the researcher key (every
  other request a key scoped to the fuzzed study: `tidysim admin create-key --study`), a
  freshly enrolled participant's token, or a fresh rater's token in a rating round;
- most path parameters (and /predict's study and participant) replaced by real names.

Checks on every response: no 5xx, the status code is documented for the operation, and the body
and content type match the documented schema. When a backend's fuzzing ends: the number of
requests (>= 1000), that every operation was fuzzed, and that every operation answered at least once with a
2xx (so the credentials and names really got through), except those that cannot (listed).

The schema is the fuzzed app's own, loaded by a fixture when the test runs (schemathesis's lazy
`from_fixture`): collecting this file builds no app and no test case. Each backend is one test
whose operations are subtests; its tally is checked when that test's world is torn down.

TIDYSIM_FUZZ_EXAMPLES=500 raises the examples per operation for an exploratory run.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import pytest
import schemathesis
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import HealthCheck
from hypothesis import settings as hypothesis_settings
from schemathesis.config._operations import OperationConfig, OperationsConfig
from schemathesis.core.result import Err
from schemathesis.schemas import BaseSchema
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from model.methods.base import save_method
from server import crud, datasets, model_registry
from server import models as m
from server.config import Settings
from server.db import engine_for, session_scope, upgrade
from server.main import create_app
from server.model_commands import fit_method
from server.schemas import SaveIn
from server.security import hash_secret, new_public_id, new_secret
from sim_scenes.catalog import get_scene
from sim_scenes.dataset import Placement
from sim_scenes.simulated import simulate_dataset
from tests.kit.api import bearer
from tests.kit.postgres import drop_postgres, fresh_postgres_url
from tests.server.access import rule_for

EXAMPLES_PER_OPERATION = int(os.environ.get("TIDYSIM_FUZZ_EXAMPLES", "10"))
MIN_REQUESTS_TOTAL = 1000
STUDY, SCENES = "sim", ["dining", "office"]
REAL_VALUES_SHARE = 3  # of every 4 cases get real names in their path (and /predict body)
# Operations that cannot answer 2xx in this world, and why.
NO_SUCCESS_EXPECTED = {
    "POST /api/studies/{study}/rating-rounds": "needs a trained NeatNet version (minutes of training)",
    "POST /api/handoff/redeem": "needs a live ticket (192 random bits); tests/server/test_handoffs.py redeems real ones",
    "POST /api/preview/redeem": "needs a live ticket (192 random bits); tests/server/test_dashboard_api.py redeems real ones",
    "GET /api/studies/{study}/models/{version}/user-space": "needs a trained NeatNet version; tests/server/test_dashboard_models_api.py",
}
# Bugs found by the fuzzer in code this suite does not own, while their owner fixes them:
# (backend, operation) -> what; the operation is skipped there, and a regression test holds it.
KNOWN_BUGS: dict[tuple[str, str], str] = {}
# Operations whose success needs a body random generation practically never produces (every
# object of a scene placed inside its surface; catalogue scene names; a consistent dataset).
# Every SEEDED_EVERY-th case of these gets a known-valid body instead, so the success path is
# fuzzed too (its neighbours in the case sequence still get the generated bodies).
SEEDED_EVERY = 4
SEEDED_AT_MOST = 10  # per operation and database (a valid import writes a whole study)
CHECKS = [schemathesis.checks.not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


# --- the world the requests land in ------------------------------------------------------------


@pytest.fixture(scope="session")
def simulated_study(tmp_path_factory) -> dict:
    """A simulated dataset and a fitted Mean-Position saved as a weights-only file (made once)."""

    work = tmp_path_factory.mktemp("fuzz-model")
    dataset, _ = simulate_dataset(STUDY, SCENES, 8, seed=0)
    method, _ = fit_method(dataset, "Mean-Position", SCENES, n_test=2, seed=0, epochs=None, work_dir=work)
    save_method(method, work / "method.pt")
    return {"dataset": dataset, "method_file": work / "method.pt"}


class FuzzWorld:
    """The real objects that generated requests are pointed at, refreshed per case."""

    def __init__(self, settings: Settings, simulated: dict) -> None:
        self.settings = settings
        with session_scope(settings) as session:
            admin_row, self.researcher_key = crud.new_api_key(session, "fuzzer")
            # every other researcher request goes with a key of the fuzzed study only
            scoped_row, self.scoped_key = crud.new_api_key(session, "fuzzer, one study", [STUDY])
            self.own_key_ids = {admin_row.id, scoped_row.id}  # never revoked by a fuzzed request
            datasets.import_dataset(session, simulated["dataset"])
            study = crud.get_study(session, STUDY)
            version = model_registry.register_version(
                session, study, simulated["method_file"], settings.data_dir / "models", activate=True
            )
            self.round_name = "fuzz-round"
            round_ = m.RatingRound(name=self.round_name, study_id=study.id, model_version_id=version.id)
            session.add(round_)
            session.flush()
            self.round_id = round_.id
            self.scene_pks = {link.scene.scene_id: link.scene.id for link in study.scene_links}
        self.simulated = simulated
        self.imported_participant = simulated["dataset"].participants[0].id
        self.participant_id = "p_000000000000"
        self.item_id = "i_000000000000"
        self.cases = 0
        self.seeded: Counter[str] = Counter()

    def reopen_study(self, session) -> m.Study:
        study = crud.get_study(session, STUDY)
        study.status = "open"  # the fuzzer may have closed it
        return study

    def fresh_participant_token(self, finished_scenes: bool = False) -> str:
        """A new participant of the study; with `finished_scenes` every scene already submitted."""

        with session_scope(self.settings) as session:
            participant, token, _ = crud.enrol(session, self.reopen_study(session), external_id=None)
            self.participant_id = participant.public_id
            if finished_scenes:
                for scene in crud.ordered_arrangements(participant):
                    objects = crud.scene_of(scene.scene).object_ids
                    body = SaveIn(seq=1, placements=[Placement(object=o, x=0.0, y=0.0) for o in objects])
                    crud.save_arrangement(session, participant, scene.scene.scene_id, body, submit=True)
        return token

    def fresh_rater_token(self, rated: bool) -> str:
        """A new rater in the round with two items to rate (both rated already if `rated`)."""
        token = new_secret("tsr_")
        with session_scope(self.settings) as session:
            rater = m.Rater(public_id=new_public_id("r"), round_id=self.round_id, token_hash=hash_secret(token))
            session.add(rater)
            session.flush()
            items = [
                m.RatingItem(
                    public_id=new_public_id("i"),
                    rater_id=rater.id,
                    position=i,
                    experiment="known-scene",
                    scene_pk=self.scene_pks[scene],
                    method="Mean-Position",
                    poses={"plate": [0.0, 0.1, 0.0]},
                    rating=5.0 if rated else None,
                    seq=1 if rated else 0,
                )
                for i, scene in enumerate(SCENES)
            ]
            session.add_all(items)
            self.item_id = items[self.cases % 2].public_id
        return token

    def aim(self, case: schemathesis.Case) -> None:
        """Set the credential the operation needs, then point names at real objects most of the time."""
        self.cases += 1
        real = self.cases % 4 < REAL_VALUES_SHARE
        needs = rule_for(case.operation.method, case.operation.path)
        headers = dict(case.headers or {})
        if needs == "researcher":
            key = self.scoped_key if self.cases % 2 else self.researcher_key
            headers["Authorization"] = bearer(key)["Authorization"]
        elif needs == "participant":
            finished = case.operation.path.endswith("/finish") and real
            headers["Authorization"] = bearer(self.fresh_participant_token(finished))["Authorization"]
        elif needs == "rater":
            headers["Authorization"] = bearer(self.fresh_rater_token(rated=self.cases % 2 == 0))["Authorization"]
        elif case.operation.path.endswith("/enrol"):
            with session_scope(self.settings) as session:
                self.reopen_study(session)
        case.headers = headers
        if "{participant_id}" in case.operation.path:
            # DELETE gets a participant of its own to remove; a preview needs saved arrangements
            self.fresh_participant_token(finished_scenes=case.operation.path.endswith("/preview"))
        if "{key_id}" in case.operation.path:
            # a key revoked by the request is one of its own, never one the fuzzer's requests use
            with session_scope(self.settings) as session:
                throwaway = crud.new_api_key(session, "fuzzed, to be revoked")[0].id
            if real or (case.path_parameters or {}).get("key_id") in self.own_key_ids:
                case.path_parameters["key_id"] = throwaway
        if not real:
            return
        names = {
            "study": STUDY,
            "scene": SCENES[self.cases % 2],
            "participant_id": self.participant_id,
            "name": self.round_name,
            "item_id": self.item_id,
            "version": 1,
        }
        for name in case.path_parameters or {}:
            if name in names:
                case.path_parameters[name] = names[name]
        if case.operation.path == "/predict" and isinstance(case.body, dict):
            case.body["study"] = STUDY
            if "participant_id" in case.body:
                case.body["participant_id"] = self.imported_participant
        if self.cases % SEEDED_EVERY == 0 and self.seeded[case.operation.label] < SEEDED_AT_MOST:
            self.seeded[case.operation.label] += 1
            self.seed_valid_body(case)

    def seed_valid_body(self, case: schemathesis.Case) -> None:
        label = f"{case.operation.method.upper()} {case.operation.path}"
        if label == "POST /api/participant/scenes/{scene}/submit":
            scene = case.path_parameters["scene"]
            objects = get_scene(scene).object_ids
            case.body = {"seq": 1, "placements": [{"object": o, "x": 0.0, "y": 0.0} for o in objects]}
        elif label == "POST /api/studies":
            case.body = {"name": f"fuzz-{self.cases}", "scenes": ["dining", "abstract_1"], "title": "t"}
        elif label == "POST /api/studies/{study}/import":
            case.path_parameters["study"] = f"imported-{self.cases}"
            case.body = self.dataset_to_import()
        elif label == "POST /api/studies/{study}/participants/{participant_id}/preview":
            case.body = {"scene": SCENES[0]}
        elif label == "POST /predict":
            examples = [{"scene": "dining", "placements": [{"object": "plate", "x": 0.0, "y": -0.1}]}]
            # a scene whose objects all have training positions (Mean-Position cannot place others)
            case.body = {"study": STUDY, "examples": examples, "target": {"scene": "dining"}}

    def dataset_to_import(self) -> dict:
        """The simulated study as a dataset file, under participant ids not used yet."""
        data = self.simulated["dataset"].model_dump(mode="json")
        data["participants"] = data["participants"][:2]
        for p in data["participants"]:
            p["id"] = f"{p['id']}-{self.cases}"
        return data


@dataclass
class Tally:
    """One backend's fuzzing so far, per operation: requests sent, answered 2xx, answered other than 401."""

    backend: str
    requests_sent: Counter[str] = field(default_factory=Counter)
    successes: Counter[str] = field(default_factory=Counter)
    past_the_door: Counter[str] = field(default_factory=Counter)


@dataclass
class Fuzzing:
    """One backend's fuzzing: the world its requests land in, the app they are sent to, their tally
    and the schema they are generated from (`api_schema` sets it when the test loads it)."""

    world: FuzzWorld
    app: FastAPI
    tally: Tally
    schema: BaseSchema | None = None


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def fuzz_world(request: pytest.FixtureRequest, tmp_path_factory, simulated_study: dict) -> Iterator[Fuzzing]:
    """One database per backend for all the operations (a fresh one per operation costs more
    than the fuzzing); the world refreshes what the fuzzer may have changed. Once the backend's
    test has fuzzed every operation, the tally is checked (`check_tally`)."""
    folder: Path = tmp_path_factory.mktemp(f"fuzz-{request.param}")
    if request.param == "sqlite":
        url = f"sqlite:///{folder / 'fuzz.db'}"
        upgrade(url)
    else:
        url = fresh_postgres_url(request.getfixturevalue("postgres_template"))
    # Fuzzing the routes, not the limits.
    settings = Settings(
        database_url=url,
        data_dir=folder / "data",
        enrol_rate_per_minute=1_000_000,
        invalid_rate_per_minute=1_000_000,
        auto_upgrade=False,
    )

    world = FuzzWorld(settings, simulated_study)
    fuzzing = Fuzzing(world, create_app(settings), Tally(request.param))
    yield fuzzing
    if request.param == "sqlite":
        engine_for(url).dispose()
    else:
        drop_postgres(url)
    if fuzzing.schema is None:
        raise RuntimeError(f"{request.param}: the test never loaded the schema (api_schema), so nothing was fuzzed")
    check_tally(fuzzing.tally, operation_labels(fuzzing.schema))


def operation_labels(schema: BaseSchema) -> set[str]:
    """Every operation's label ("GET /healthz"); an operation the schema cannot describe raises why."""
    labels = set()
    for result in schema.get_all_operations():
        if isinstance(result, Err):
            raise result.err()
        labels.add(result.ok().label)
    return labels


@pytest.fixture
def api_schema(fuzz_world: Fuzzing) -> BaseSchema:
    """The fuzzed app's OpenAPI schema with the generation settings of this suite."""
    schema = schemathesis.openapi.from_dict(fuzz_world.app.openapi())
    schema.config.generation.update(max_examples=EXAMPLES_PER_OPERATION, allow_x00=True, deterministic=True)
    # The first /predict loads the active model version (torch): over 10 s on a loaded machine.
    schema.config.update(request_timeout=60)
    # The coverage phase derives over a thousand boundary cases from the dataset schema of the import
    # alone (a minute on a loaded machine); the import keeps the examples, fuzzing and seeded phases.
    schema.config.operations = OperationsConfig(
        operations=[
            OperationConfig.from_dict({"include-path-regex": "/import$", "phases": {"coverage": {"enabled": False}}}),
        ]
    )
    fuzz_world.schema = schema
    return schema


@pytest.fixture(autouse=True)
def _string_node_id(request: pytest.FixtureRequest) -> None:
    """schemathesis 4.32's lazy loader reads `node._nodeid`, which pytest 9.2 replaced by a
    structured id (pytest-dev/pytest#14758); it only relabels its subtests' reports with it."""
    request.node._nodeid = request.node.nodeid


@pytest.mark.timeout(1800)  # every operation of the schema in one test (600 s is the suite's bound per test)
@schemathesis.pytest.from_fixture("api_schema").parametrize()
@hypothesis_settings(deadline=None, suppress_health_check=list(HealthCheck), database=None)
def test_api_conforms_to_its_schema(case: schemathesis.Case, fuzz_world: Fuzzing) -> None:
    fuzz(case, fuzz_world)


def fuzz(case: schemathesis.Case, fuzzing: Fuzzing) -> None:
    label, tally = case.operation.label, fuzzing.tally
    if (tally.backend, label) in KNOWN_BUGS:
        pytest.xfail(KNOWN_BUGS[(tally.backend, label)])
    fuzzing.world.aim(case)
    tally.requests_sent[label] += 1
    response = case.call_and_validate(app=fuzzing.app, checks=CHECKS)
    tally.successes[label] += 200 <= response.status_code < 300
    tally.past_the_door[label] += response.status_code != 401


def check_tally(tally: Tally, operations: set[str]) -> None:
    """After one backend's fuzzing: every operation fuzzed, enough requests, and every operation
    got past the door (not only 401) and answered 2xx at least once (except those that cannot)."""
    sent, backend = tally.requests_sent, tally.backend
    reached = set(sent) | {label for (b, label) in KNOWN_BUGS if b == backend}
    assert operations <= reached, f"{backend}: operations never fuzzed: {sorted(operations - reached)}"
    total = sum(sent.values())
    print(f"\nfuzzing on {backend}: {total} requests over {len(operations)} operations")
    for op in sorted(operations):
        print(f"  {op:60} {sent[op]:5} requests, {tally.successes[op]:4} 2xx, {sent[op] - tally.past_the_door[op]:4} 401")
    assert total >= MIN_REQUESTS_TOTAL, f"{backend}: only {total} requests were generated"
    locked_out = sorted(op for op in operations if tally.past_the_door[op] == 0)
    assert not locked_out, f"{backend}: every request was refused at the door (401): {locked_out}"
    never_succeeded = sorted(op for op in operations if tally.successes[op] == 0 and op not in NO_SUCCESS_EXPECTED)
    assert not never_succeeded, f"{backend}: no generated request ever succeeded: {never_succeeded}"


def test_the_tally_fails_an_operation_that_never_got_through() -> None:
    """check_tally (run when a backend's fuzzing ends) can fail: a tally whose only answers were 401."""
    tally = Tally("sqlite", requests_sent=Counter({"GET /x": MIN_REQUESTS_TOTAL}))
    with pytest.raises(AssertionError, match="refused at the door"):
        check_tally(tally, {"GET /x"})


# --- regressions: bugs the fuzzer found, kept as plain tests ----------------------------------


def test_timestamps_carry_their_time_zone_on_every_database(client, admin: dict, study: str) -> None:
    """SQLite drops the zone of a stored datetime; answers said "2026-01-01T10:00:00" (not an
    RFC 3339 date-time, and different from PostgreSQL's) until the column type restored UTC."""

    client.post(f"/api/studies/{study}/enrol", json={"consent": True})
    created = client.get(f"/api/studies/{study}", headers=admin).json()["created_at"]
    started = client.get(f"/api/studies/{study}/participants", headers=admin).json()[0]["started_at"]
    exported = client.get(f"/api/studies/{study}/export", headers=admin).json()["participants"][0]["started_at"]
    for stamp in (created, started, exported):
        assert datetime.fromisoformat(stamp).utcoffset() is not None, stamp


def _dataset(study_fields: dict) -> dict:
    scenes = [get_scene("dining").model_dump(mode="json")]
    return {
        "format": "tidysim-dataset",
        "version": 1,
        "study": {"name": "x", **study_fields},
        "scenes": scenes,
        "participants": [],
    }


@pytest.mark.parametrize(
    ("study_fields", "field"),
    [
        ({"scenes": []}, "scenes"),
        ({"scenes": ["dining"], "title": "t" * 300}, "title"),
        ({"scenes": ["not_in_the_file"]}, "scenes"),
    ],
)
def test_import_of_an_invalid_study_is_422_naming_the_field(client, admin: dict, study_fields: dict, field: str) -> None:
    """The first two were 500s: the importer built its StudyIn without handling a refusal."""
    response = client.post("/api/studies/imported/import", json=_dataset(study_fields), headers=admin)
    assert response.status_code == 422, response.text
    assert any(field in map(str, e["loc"]) or field in e["msg"] for e in response.json()["detail"]), response.text
    assert client.get("/api/studies/imported", headers=admin).status_code == 404  # nothing stored


def test_a_rating_is_stored_not_a_503(settings: Settings, simulated_study: dict) -> None:
    """Found by the fuzzer: every rating PUT on PostgreSQL answered 503: SELECT ... FOR UPDATE over
    the outer join of RatingItem.scene was refused (FeatureNotSupported). Fixed in server/ratings.py
    by its owner (c95f898)."""

    world = FuzzWorld(settings, simulated_study)
    token = world.fresh_rater_token(rated=False)
    with TestClient(create_app(settings)) as client:
        r = client.put(f"/api/rater/items/{world.item_id}", json={"seq": 1, "rating": 7.5}, headers=bearer(token))
    assert r.status_code == 200, r.text


def test_an_integer_beyond_the_database_range_is_422_not_503(client, admin: dict, settings: Settings) -> None:
    """Found by the fuzzer: a rating round's model_version of -6363725295431920 reached PostgreSQL
    (NumericValueOutOfRange) and was answered 503 "database unavailable, retry"; SQLite raised
    OverflowError (500) for values beyond 64 bits. Both are the client's input: 422."""
    client.post("/api/studies", json={"name": "ranged", "scenes": ["dining"]}, headers=admin)
    for value in (-6363725295431920, 2**70):
        r = client.post("/api/studies/ranged/models/%d/activate" % value, headers=admin)
        assert r.status_code in (404, 422), r.text
        r = client.post("/api/studies/ranged/rating-rounds", json={"name": "r", "model_version": value}, headers=admin)
        assert r.status_code in (404, 422), r.text
        assert r.status_code != 503
