"""The prediction service: model versions, /predict (inline examples, a participant's data, object
lists with unseen names), clear errors, model swaps under load, refused checkpoints."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import torch
from fastapi.testclient import TestClient

from server import crud, datasets, model_registry
from server.db import session_scope
from sim_scenes.simulated import simulate_dataset

SCENES = ["dining", "office"]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory) -> dict:  # noqa: ANN001
    """A small simulated study and two fitted methods saved as weights-only files (fitted once)."""
    from model.methods.base import save_method
    from server.model_commands import fit_method

    work = tmp_path_factory.mktemp("fitted")
    dataset, _ = simulate_dataset("sim", SCENES, 12, seed=0)
    files = {}
    for name, epochs in [("Mean-Position", None), ("NeatNet", 40)]:
        method, split = fit_method(dataset, name, SCENES, n_test=3, seed=0, epochs=epochs, work_dir=work / name)
        save_method(method, work / f"{name}.pt")
        files[name] = work / f"{name}.pt"
    return {"dataset": dataset, "files": files, "test_ids": split.test_ids}


@pytest.fixture
def served(settings, client: TestClient, fitted: dict) -> dict:  # noqa: ANN001
    """The study imported, Mean-Position registered as v1 (active) and NeatNet as v2."""
    with session_scope(settings) as session:
        datasets.import_dataset(session, fitted["dataset"])
        study = crud.get_study(session, "sim")
        store = settings.data_dir / "models"
        model_registry.register_version(session, study, fitted["files"]["Mean-Position"], store, activate=True)
        model_registry.register_version(session, study, fitted["files"]["NeatNet"], store)
    return fitted


EXAMPLES = [{"scene": "dining", "placements": [
    {"object": "plate", "x": 0.0, "y": -0.15}, {"object": "fork", "x": -0.2, "y": -0.15, "yaw": 1.57},
    {"object": "knife", "x": 0.2, "y": -0.15, "yaw": 1.57}, {"object": "cup", "x": 0.25, "y": 0.05}]}]  # fmt: skip


def post(client: TestClient, admin: dict, **body):  # noqa: ANN003, ANN201
    return client.post("/predict", json={"study": "sim", **body}, headers=admin)


def test_active_model_places_every_object_of_a_scene(client: TestClient, admin: dict, served: dict) -> None:
    r = post(client, admin, examples=EXAMPLES, target={"scene": "dining"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["method"] == "Mean-Position" and body["model_version"] == 1
    assert {p["object"] for p in body["poses"]} == {"plate", "fork", "knife", "spoon", "cup", "glass", "napkin", "bowl", "salt", "pepper"}


def test_neatnet_places_unseen_object_names(client: TestClient, admin: dict, served: dict) -> None:
    names = ["laptop", "coffee mug", "stapler", "desk lamp"]
    r = post(client, admin, method="NeatNet", examples=EXAMPLES, target={"objects": [{"name": n} for n in names], "surface": [1.4, 0.7]})
    assert r.status_code == 200, r.text
    poses = r.json()["poses"]
    assert [p["name"] for p in poses] == names and r.json()["method"] == "NeatNet"
    assert all(abs(p["x"]) < 2 and abs(p["y"]) < 2 for p in poses)


def test_examples_change_neatnet_predictions(client: TestClient, admin: dict, served: dict) -> None:
    """Personalised: the same target with mirrored examples gets a different arrangement."""
    mirrored = [{"scene": "dining", "placements": [{**p, "x": -p["x"]} for p in EXAMPLES[0]["placements"]]}]
    a = post(client, admin, method="NeatNet", examples=EXAMPLES, target={"scene": "office"}).json()["poses"]
    b = post(client, admin, method="NeatNet", examples=mirrored, target={"scene": "office"}).json()["poses"]
    assert max(abs(p["x"] - q["x"]) for p, q in zip(a, b)) > 1e-4


def test_participant_examples(client: TestClient, admin: dict, served: dict) -> None:
    pid = served["test_ids"][0]
    r = post(client, admin, method="NeatNet", participant_id=pid, target={"scene": "office"})
    assert r.status_code == 200 and len(r.json()["poses"]) == 11
    assert post(client, admin, participant_id="p_nobody", target={"scene": "office"}).status_code == 404


@pytest.mark.parametrize(
    ("body", "status", "words"),
    [
        ({"method": "NeatNet", "target": {"objects": [{"name": "flibbertigibbet"}]}, "examples": EXAMPLES}, 422, "flibbertigibbet"),
        ({"target": {"objects": []}, "examples": EXAMPLES}, 422, "at least 1"),
        ({"target": {"objects": [{"name": f"cup {i}"} for i in range(41)]}}, 422, "at most 40"),
        ({"target": {"scene": "dining"}, "examples": [{"scene": "garage", "placements": [{"object": "x", "x": 0, "y": 0}]}]}, 422, "garage"),
        ({"target": {"scene": "dining"}, "examples": [{"scene": "dining", "placements": [{"object": "teapot", "x": 0, "y": 0}]}]}, 422, "teapot"),
        ({"target": {"scene": "dining", "objects": [{"name": "cup"}]}}, 422, "exactly one"),
        ({"target": {"objects": [{"name": "cup"}, {"name": "Cup"}]}}, 422, "twice"),
        ({"method": "Pose-Graph", "target": {"scene": "dining"}}, 404, "tidysim models fit"),
        ({"method": "NeatNet", "target": {"scene": "dining"}}, 422, "cannot answer"),
    ],
)
def test_bad_requests_are_clear(client: TestClient, admin: dict, served: dict, body: dict, status: int, words: str) -> None:
    r = post(client, admin, **body)
    assert r.status_code == status and words.lower() in r.text.lower(), r.text


def test_predict_needs_a_researcher_key(client: TestClient, served: dict) -> None:
    assert client.post("/predict", json={"study": "sim", "target": {"scene": "dining"}}).status_code == 401


def test_swap_while_requests_are_in_flight(live_server, admin: dict, served: dict) -> None:  # noqa: ANN001
    import httpx

    stop = threading.Event()
    seen: list[tuple[int, str]] = []
    failures: list[str] = []

    def hammer() -> None:
        with httpx.Client(base_url=live_server.url, headers=admin, timeout=30) as http:
            while not stop.is_set():
                r = http.post("/predict", json={"study": "sim", "examples": EXAMPLES, "target": {"scene": "office"}})
                if r.status_code != 200:
                    failures.append(r.text)
                else:
                    seen.append((r.json()["model_version"], r.json()["method"]))

    with ThreadPoolExecutor(4) as pool, httpx.Client(base_url=live_server.url, headers=admin, timeout=60) as http:
        for _ in range(4):
            pool.submit(hammer)
        for version in (2, 1, 2):
            assert http.post(f"/api/studies/sim/models/{version}/activate").status_code == 200
            before = len(seen)
            while not any(v == version for v, _ in seen[before:]):  # the swap is picked up, no restart
                if failures:
                    break
        stop.set()
    assert not failures and {v for v, _ in seen} == {1, 2}
    assert set(seen) == {(1, "Mean-Position"), (2, "NeatNet")}


def test_tampered_checkpoint_is_refused(client: TestClient, settings, admin: dict, served: dict) -> None:  # noqa: ANN001
    with session_scope(settings) as session:
        row = model_registry.get_version(session, crud.get_study(session, "sim"), 2)
        path = Path(row.checkpoint_path)
    blob = torch.load(path, weights_only=True)
    blob["config"]["seed"] = 1  # still a valid weights-only file, but not the registered one
    torch.save(blob, path)
    r = client.post("/api/studies/sim/models/2/activate", headers=admin)
    assert r.status_code == 409 and "changed since registration" in r.json()["detail"]
    assert post(client, admin, method="NeatNet", examples=EXAMPLES, target={"scene": "dining"}).status_code == 409


class Evil:
    def __reduce__(self):  # noqa: ANN204
        return (Path("/tmp/tidysim-pwned").touch, ())


def test_foreign_pickle_is_never_executed(settings, tmp_path, served: dict) -> None:  # noqa: ANN001
    foreign = tmp_path / "foreign.pt"
    torch.save({"method": "Mean-Position", "config": {}, "state": Evil()}, foreign)
    Path("/tmp/tidysim-pwned").unlink(missing_ok=True)
    with session_scope(settings) as session, pytest.raises(model_registry.CheckpointRefused, match="not a weights-only"):
        model_registry.register_version(session, crud.get_study(session, "sim"), foreign, tmp_path / "store")
    assert not Path("/tmp/tidysim-pwned").exists()
