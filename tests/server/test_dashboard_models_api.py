"""The REST data behind the dashboard's Models and Rating rounds pages: a NeatNet version's user
space (a point per participant, the truth sidecar's labels) and the study's rating rounds with
each rater's progress; scoped keys meet other studies' as unknown."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from model.evaluation import participant_examples
from model.methods.base import save_method
from server import crud, datasets, model_registry
from server.db import session_scope
from server.model_commands import fit_method
from sim_scenes.simulated import save_truth, simulate_dataset
from sim_scenes.truth import study_sidecar_path
from tests.kit.api import bearer

STUDY = "space"
SCENES = ["dining"]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory) -> dict:
    """A simulated 10-participant study, its truth, a NeatNet (few epochs) and a Mean-Position."""

    work = tmp_path_factory.mktemp("space")
    dataset, truth = simulate_dataset(STUDY, SCENES, 10, seed=2)
    save_truth(truth, work / "truth.json")
    method, split = fit_method(
        dataset, "NeatNet", SCENES, n_test=3, seed=0, epochs=5, work_dir=work / "nn", overrides={"lr": 0.02}
    )
    save_method(method, work / "neatnet.pt")
    baseline, _ = fit_method(dataset, "Mean-Position", SCENES, n_test=3, seed=0, epochs=None, work_dir=work / "mp")
    save_method(baseline, work / "mean.pt")
    return {
        "dataset": dataset,
        "truth": truth,
        "truth_file": work / "truth.json",
        "method": method,
        "split": split,
        "neatnet": work / "neatnet.pt",
        "mean": work / "mean.pt",
    }


@pytest.fixture
def served(settings, fitted: dict) -> dict:
    """The study imported; NeatNet v1 (active, with its test split), Mean-Position v2."""
    with session_scope(settings) as session:
        datasets.import_dataset(session, fitted["dataset"])
        study = crud.get_study(session, STUDY)
        store = settings.data_dir / "models"
        model_registry.register_version(
            session,
            study,
            fitted["neatnet"],
            store,
            activate=True,
            metrics={"test_participants": fitted["split"].test_ids},
            scenes=SCENES,
        )
        model_registry.register_version(session, study, fitted["mean"], store, scenes=SCENES)
    return fitted


def scoped_key(settings, studies: list[str]) -> dict[str, str]:
    with session_scope(settings) as session:
        return bearer(crud.create_api_key(session, "scoped", studies=studies))


def test_user_space_is_a_point_per_participant_from_the_model(client: TestClient, admin: dict, served: dict, settings) -> None:
    r = client.get(f"/api/studies/{STUDY}/models/1/user-space", headers=admin)
    assert r.status_code == 200, r.text
    space = r.json()
    dataset = served["dataset"]
    assert space["model_version"] == 1 and space["latent_dim"] == 2 and space["axes"] == ["u[0]", "u[1]"]
    assert sorted(p["participant_id"] for p in space["points"]) == sorted(p.id for p in dataset.participants)
    trained_ids = {p["participant_id"] for p in space["points"] if p["trained"]}
    assert trained_ids == set(served["split"].train_ids)
    # the same vectors the fitted network gives for each participant's arrangements
    ids = [p["participant_id"] for p in space["points"]]
    expected = served["method"].trained.user_vectors([participant_examples(dataset, pid, SCENES) for pid in ids])
    got = np.array([[p["x"], p["y"]] for p in space["points"]])
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)
    assert space["labels"] == [] and all(p["labels"] == {} for p in space["points"])  # no sidecar on the server


def test_user_space_carries_the_truth_labels(client: TestClient, admin: dict, served: dict, settings) -> None:
    path = study_sidecar_path(settings.data_dir, STUDY)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(served["truth_file"].read_bytes())
    space = client.get(f"/api/studies/{STUDY}/models/1/user-space", headers=admin).json()
    sidecar = served["truth"].study_truth()
    assert space["labels"], "the simulated participants differ in some label"
    external = {p.id: p.external_id for p in served["dataset"].participants}
    for point in space["points"]:
        person = sidecar.find(point["participant_id"], external[point["participant_id"]])
        assert point["labels"] == {n: str(person.labels[n]) for n in space["labels"]}


def test_user_space_refusals(client: TestClient, admin: dict, served: dict, settings) -> None:
    r = client.get(f"/api/studies/{STUDY}/models/2/user-space", headers=admin)
    assert r.status_code == 422 and "only NeatNet" in r.text
    assert client.get(f"/api/studies/{STUDY}/models/3/user-space", headers=admin).status_code == 404
    assert client.get(f"/api/studies/{STUDY}/models/1/user-space").status_code == 401
    other = scoped_key(settings, ["elsewhere"])
    r = client.get(f"/api/studies/{STUDY}/models/1/user-space", headers=other)
    assert r.status_code == 404 and STUDY in r.text
    assert client.get(f"/api/studies/{STUDY}/models/1/user-space", headers=scoped_key(settings, [STUDY])).status_code == 200


def test_rating_rounds_list_each_raters_progress(client: TestClient, admin: dict, served: dict, settings) -> None:
    assert client.get(f"/api/studies/{STUDY}/rating-rounds", headers=admin).json() == []
    raters = served["split"].test_ids[:2]
    body = {"name": "progress", "participants": raters, "experiments": ["known-scene"]}
    r = client.post(f"/api/studies/{STUDY}/rating-rounds", json=body, headers=admin)
    assert r.status_code == 201, r.text
    created = r.json()["raters"]
    first = bearer(created[0]["token"])
    items = client.get("/api/rater/items", headers=first).json()["items"]
    for seq, item in enumerate(items[:2], start=1):
        rated = client.put(f"/api/rater/items/{item['item_id']}", json={"seq": seq, "rating": 5.0}, headers=first)
        assert rated.json()["applied"]

    listing = client.get(f"/api/studies/{STUDY}/rating-rounds", headers=admin)
    (listed,) = listing.json()
    assert listed["name"] == "progress" and listed["model_version"] == 1 and listed["study"] == STUDY
    progress = {p["participant_id"]: p for p in listed["raters"]}
    assert [progress[c["participant_id"]]["items"] for c in created] == [c["items"] for c in created]
    assert progress[created[0]["participant_id"]]["rated"] == 2 and progress[created[1]["participant_id"]]["rated"] == 0
    assert all(p["state"] == "started" and p["finished_at"] is None for p in progress.values())
    assert "tsr_" not in listing.text  # rater tokens are shown once, at creation

    other = scoped_key(settings, ["elsewhere"])
    assert client.get(f"/api/studies/{STUDY}/rating-rounds", headers=other).status_code == 404
    assert client.get(f"/api/studies/{STUDY}/rating-rounds").status_code == 401
