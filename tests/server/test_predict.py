"""The prediction service: model versions, /predict (inline examples, a participant's data, object
lists with unseen names), clear errors, model swaps under load, refused checkpoints."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
import torch
from fastapi.testclient import TestClient

from model import embeddings
from model.methods.base import save_method
from model.placement import SLACK
from server import crud, datasets, model_registry, predict
from server.cli import main
from server.config import get_settings
from server.db import session_scope
from server.main import create_app
from server.model_commands import fit_method
from sim_scenes.catalog import catalog
from sim_scenes.simulated import simulate_dataset
from tests.server.test_scenes import write_scene

SCENES = ["dining", "office"]
BASELINES = ["Nearest-Neighbour", "Weighted-kNN-Regression", "Mean-With-Offset", "kNN-Scene-Projection"]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory) -> dict:
    """A small simulated study and two fitted methods saved as weights-only files (fitted once)."""

    work = tmp_path_factory.mktemp("fitted")
    dataset, _ = simulate_dataset("sim", SCENES, 12, seed=0)
    files = {}
    for name, epochs in [("Mean-Position", None), ("NeatNet", 40), *((b, None) for b in BASELINES)]:
        # small data: the default lr can diverge
        overrides = {"lr": 0.02, "observed_input": True} if name == "NeatNet" else None
        method, split = fit_method(
            dataset, name, SCENES, n_test=3, seed=0, epochs=epochs, work_dir=work / name, overrides=overrides
        )
        save_method(method, work / f"{name}.pt")
        files[name] = work / f"{name}.pt"
    return {"dataset": dataset, "files": files, "test_ids": split.test_ids}


@pytest.fixture
def served(settings, client: TestClient, fitted: dict) -> dict:
    """The study imported, Mean-Position registered as v1 (active), NeatNet as v2, then the baselines
    that place objects relative to the user's (v3...)."""
    with session_scope(settings) as session:
        datasets.import_dataset(session, fitted["dataset"])
        study = crud.get_study(session, "sim")
        store = settings.data_dir / "models"
        model_registry.register_version(session, study, fitted["files"]["Mean-Position"], store, activate=True)
        for name in ["NeatNet", *BASELINES]:
            model_registry.register_version(session, study, fitted["files"][name], store)
    return fitted


EXAMPLES = [
    {
        "scene": "dining",
        "placements": [
            {"object": "plate", "x": 0.0, "y": -0.15},
            {"object": "fork", "x": -0.2, "y": -0.15, "yaw": 1.57},
            {"object": "knife", "x": 0.2, "y": -0.15, "yaw": 1.57},
            {"object": "cup", "x": 0.25, "y": 0.05},
        ],
    }
]


def post(client: TestClient, admin: dict, **body):
    return client.post("/predict", json={"study": "sim", **body}, headers=admin)


def test_active_model_places_every_object_of_a_scene(client: TestClient, admin: dict, served: dict) -> None:
    r = post(client, admin, examples=EXAMPLES, target={"scene": "dining"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["method"] == "Mean-Position" and body["model_version"] == 1
    dining = {"plate", "fork", "knife", "spoon", "cup", "glass", "napkin", "bowl", "salt", "pepper"}
    assert {p["object"] for p in body["poses"]} == dining


def test_neatnet_places_unseen_object_names(client: TestClient, admin: dict, served: dict) -> None:
    names = ["laptop", "coffee mug", "stapler", "desk lamp"]
    r = post(
        client,
        admin,
        method="NeatNet",
        examples=EXAMPLES,
        target={"objects": [{"name": n} for n in names], "surface": [1.4, 0.7]},
    )
    assert r.status_code == 200, r.text
    poses = r.json()["poses"]
    assert [p["name"] for p in poses] == names and r.json()["method"] == "NeatNet"
    assert all(abs(p["x"]) < 2 and abs(p["y"]) < 2 for p in poses)


def test_a_scene_in_the_servers_scene_folders_is_a_target(settings, admin: dict, served: dict, tmp_path: Path) -> None:
    """A scene of TIDYSIM_SCENE_DIRS, in no study, is found by /predict as by study creation."""

    write_scene(tmp_path / "lab", "counter")
    body = {"study": "sim", "method": "NeatNet", "examples": EXAMPLES, "target": {"scene": "counter"}}
    with TestClient(create_app(settings.model_copy(update={"scene_dirs": [tmp_path / "lab"]}))) as lab:
        r = lab.post("/predict", json=body, headers=admin)
        assert r.status_code == 200, r.text
        assert [p["object"] for p in r.json()["poses"]] == ["thing_0", "thing_1", "thing_2"]
    with TestClient(create_app(settings)) as elsewhere:  # a server without that folder
        missing = elsewhere.post("/predict", json=body, headers=admin)
        assert missing.status_code == 422 and "counter" in missing.text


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


def test_names_never_seen_anywhere_are_placed(client: TestClient, admin: dict, served: dict) -> None:
    """Names that no catalogue scene has (so never in training) still get a pose on the surface,
    and the answer depends on the names (the word embeddings are used)."""

    known = {o.name for s in catalog().values() for o in s.objects} | {o.id for s in catalog().values() for o in s.objects}
    names = ["pineapple", "stapler", "umbrella", "guitar"]
    assert not known & set(names)
    surface = [1.4, 0.7]
    body = {"method": "NeatNet", "examples": EXAMPLES}
    r = post(
        client,
        admin,
        **{**body, "target": {"objects": [{"name": n, "size": [0.1, 0.1, 0.1]} for n in names], "surface": surface}},
    )
    assert r.status_code == 200, r.text
    poses = r.json()["poses"]
    assert [p["name"] for p in poses] == names and len({p["object"] for p in poses}) == 4
    assert all(abs(p["x"]) <= surface[0] / 2 and abs(p["y"]) <= surface[1] / 2 for p in poses)
    swapped = [names[1], names[0], *names[2:]]
    q = post(
        client,
        admin,
        **{**body, "target": {"objects": [{"name": n, "size": [0.1, 0.1, 0.1]} for n in swapped], "surface": surface}},
    )
    by_name = {p["name"]: (p["x"], p["y"]) for p in q.json()["poses"]}
    assert by_name["pineapple"] != by_name["stapler"]


@pytest.mark.parametrize(
    ("body", "status", "words"),
    [
        ({"method": "NeatNet", "target": {"objects": [{"name": "qwxv"}]}, "examples": EXAMPLES}, 422, "qwxv"),
        ({"target": {"objects": []}, "examples": EXAMPLES}, 422, "at least 1"),
        ({"target": {"objects": [{"name": f"cup {i}"} for i in range(41)]}}, 422, "at most 40"),
        (
            {"target": {"scene": "dining"}, "examples": [{"scene": "garage", "placements": [{"object": "x", "x": 0, "y": 0}]}]},
            422,
            "garage",
        ),
        (
            {
                "target": {"scene": "dining"},
                "examples": [{"scene": "dining", "placements": [{"object": "teapot", "x": 0, "y": 0}]}],
            },
            422,
            "teapot",
        ),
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
    assert client.post("/predict", json={"nonsense": True}).status_code == 401  # no key: 401 before the body
    wrong = {"Authorization": "Bearer tsk_not-a-key-of-this-server"}
    r = client.post("/predict", json={"study": "sim", "examples": EXAMPLES, "target": {"scene": "dining"}}, headers=wrong)
    assert r.status_code == 401 and "unknown or revoked" in r.json()["detail"]


def test_predict_transport_errors_match_the_rest_of_the_api(client: TestClient, admin: dict, served: dict) -> None:
    """/predict is served ahead of FastAPI's routing (server/api/predict.py PredictFastPath): its
    transport errors must still look like every other route's."""
    r = client.post("/predict", content=b"study=sim", headers={**admin, "Content-Type": "application/x-www-form-urlencoded"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body"] and "application/json" in r.text
    r = client.post("/predict", content=b'{"study": "sim", ', headers={**admin, "Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["type"] == "json_invalid"
    r = client.post("/predict", json={"study": "sim", "target": {"scene": "dining"}, "extra": 1}, headers=admin)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "extra"]
    r = client.post("/predict", json={"study": "sim"}, headers={"Authorization": "Basic abc"})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    huge = {"study": "sim", "target": {"scene": "dining"}, "method": "x" * 300_000}
    assert client.post("/predict", json=huge, headers=admin).status_code == 413  # the body cap applies here too
    r = client.post("/predict", json={"study": "nope", "target": {"scene": "dining"}}, headers=admin)
    assert r.status_code == 404 and "nope" in r.json()["detail"]


def test_predict_answers_cross_origin_requests_when_cors_is_configured(settings, served: dict, researcher_key: str) -> None:
    app = create_app(settings.model_copy(update={"cors_origins": ["https://lab.example"]}))
    with TestClient(app) as client:
        r = client.post(
            "/predict",
            json={"study": "sim", "examples": EXAMPLES, "target": {"scene": "dining"}},
            headers={"Authorization": f"Bearer {researcher_key}", "Origin": "https://lab.example"},
        )
    assert r.status_code == 200 and r.headers["access-control-allow-origin"] == "https://lab.example"


def test_swap_while_requests_are_in_flight(live_server, admin: dict, served: dict) -> None:
    """Four clients keep asking while the active version changes three times: no request fails,
    every answer comes from a whole model (version and method agree), and a request that ran
    entirely after an activation returned (with no other activation begun meanwhile) is answered
    by the newly active version: the swap needs no restart."""

    stop = threading.Event()
    progress = threading.Condition()
    answers: list[tuple[int, int, int]] = []  # (activations done at start, begun at the end, version)
    methods: set[tuple[int, str]] = set()
    failures: list[str] = []
    counts = {"begun": 0, "done": 0}

    def hammer() -> None:
        # A request may wait while a version is loaded (torch, the embeddings) on a busy machine:
        # a client-side timeout would count as a failed request.
        with httpx.Client(base_url=live_server.url, headers=admin, timeout=120) as http:
            while not stop.is_set():
                done_at_start = counts["done"]
                try:
                    r = http.post("/predict", json={"study": "sim", "examples": EXAMPLES, "target": {"scene": "dining"}})
                except httpx.HTTPError as exc:
                    r, problem = None, repr(exc)
                with progress:
                    if r is not None and r.status_code == 200:
                        answers.append((done_at_start, counts["begun"], r.json()["model_version"]))
                        methods.add((r.json()["model_version"], r.json()["method"]))
                    else:
                        failures.append(problem if r is None else f"{r.status_code} {r.text}")
                    progress.notify_all()

    versions = [1, 2, 1, 2]  # versions[k]: active after k activations (v1 is active at the start)
    with ThreadPoolExecutor(4) as pool, httpx.Client(base_url=live_server.url, headers=admin, timeout=300) as http:
        workers = [pool.submit(hammer) for _ in range(4)]
        try:
            for k, version in enumerate(versions[1:], start=1):
                with progress:  # some answers from the current version before each swap
                    assert progress.wait_for(lambda: sum(a[0] == k - 1 for a in answers) >= 4 or failures, timeout=180)
                counts["begun"] += 1
                assert http.post(f"/api/studies/sim/models/{version}/activate").status_code == 200
                counts["done"] += 1
            with progress:
                assert progress.wait_for(lambda: sum(a[0] == len(versions) - 1 for a in answers) >= 4 or failures, timeout=180)
        finally:
            stop.set()  # else a failed assertion leaves the pool's shutdown waiting for the clients forever
        for worker in workers:
            worker.result(timeout=180)  # its last request may take as long as the client allows
    assert not failures, failures[:3]
    assert methods == {(1, "Mean-Position"), (2, "NeatNet")}
    settled = [(done, version) for done, begun, version in answers if begun == done]
    assert {done for done, _ in settled} == set(range(len(versions)))
    for done, version in settled:
        assert version == versions[done], f"a request after activation {done} got v{version}, not v{versions[done]}"


def test_tampered_checkpoint_is_refused(client: TestClient, settings, admin: dict, served: dict) -> None:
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
    def __reduce__(self):
        return (Path("/tmp/tidysim-pwned").touch, ())


def test_foreign_pickle_is_never_executed(settings, tmp_path, served: dict) -> None:
    foreign = tmp_path / "foreign.pt"
    torch.save({"method": "Mean-Position", "config": {}, "state": Evil()}, foreign)
    Path("/tmp/tidysim-pwned").unlink(missing_ok=True)
    with session_scope(settings) as session, pytest.raises(model_registry.CheckpointRefused, match="not a weights-only"):
        model_registry.register_version(session, crud.get_study(session, "sim"), foreign, tmp_path / "store")
    assert not Path("/tmp/tidysim-pwned").exists()


def test_tampered_network_file_is_refused(client: TestClient, settings, admin: dict, served: dict) -> None:
    """NeatNet's network lives in a file of its own; changing it is caught too."""
    with session_scope(settings) as session:
        row = model_registry.get_version(session, crud.get_study(session, "sim"), 2)
        network = Path(row.checkpoint_path).parent / "network.pt"
    payload = torch.load(network, weights_only=True)
    next(t for t in payload["model"].values() if torch.is_tensor(t)).add_(0.5)
    torch.save(payload, network)
    r = post(client, admin, method="NeatNet", examples=EXAMPLES, target={"scene": "dining"})
    assert r.status_code == 409 and "changed since registration" in r.json()["detail"], r.text


def test_pickle_swapped_in_with_a_matching_hash_is_never_executed(
    client: TestClient, settings, admin: dict, served: dict
) -> None:
    """Even someone who can also rewrite the recorded SHA-256 gets no code run: the file is only
    ever read with weights_only=True, and the refusal says why."""
    marker = Path(settings.data_dir) / "pwned"
    with session_scope(settings) as session:
        row = model_registry.get_version(session, crud.get_study(session, "sim"), 2)
        path = Path(row.checkpoint_path)
        torch.save({"method": "NeatNet", "config": {}, "state": Touch(str(marker))}, path)
        row.checkpoint_sha256 = model_registry.folder_sha256(path.parent)
    r = client.post("/api/studies/sim/models/2/activate", headers=admin)
    assert r.status_code == 409 and "not a weights-only" in r.json()["detail"], r.text
    r = post(client, admin, method="NeatNet", examples=EXAMPLES, target={"scene": "dining"})
    assert r.status_code == 409 and "not a weights-only" in r.json()["detail"], r.text
    assert not marker.exists()
    active = client.get("/api/studies/sim/models", headers=admin).json()
    assert [v["version"] for v in active if v["active"]] == [1]  # the refused version was not activated


class Touch:
    """Creates a file if (and only if) it is ever unpickled."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (Path.touch, (Path(self.path),))


@pytest.mark.slow  # two client processes against the live server
def test_robot_client_example_prints_the_tidy_arrangement(live_server, admin: dict, served: dict) -> None:
    """examples/robot_client.py, as a robot would run it, against a live server."""

    script = Path(__file__).resolve().parents[2] / "examples" / "robot_client.py"
    env = {"TIDYSIM_URL": live_server.url, "TIDYSIM_KEY": admin["Authorization"].removeprefix("Bearer "), "PATH": ""}
    done = subprocess.run(
        [sys.executable, str(script), "--study", "sim", "--method", "NeatNet"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("NeatNet (model v2 of study 'sim') says:")
    for name in ("laptop", "coffee mug", "notepad", "pen", "stapler"):
        assert any(line.startswith(name) and line.endswith(" cm") for line in done.stdout.splitlines()), done.stdout
    assert "(in place)" in next(line for line in done.stdout.splitlines() if line.startswith("laptop"))  # observed, kept
    refused = subprocess.run(
        [sys.executable, str(script), "--study", "nosuch"], env=env, capture_output=True, text=True, timeout=60
    )
    assert refused.returncode == 1 and "TidySim refused the request (404)" in refused.stderr


def test_cli_lists_and_activates_and_the_server_follows(
    settings, client: TestClient, admin: dict, served: dict, monkeypatch, capsys
) -> None:
    """`tidysim models list / activate` in another "process" (the CLI); the running app answers
    with the newly active version at the next request, without a restart."""

    monkeypatch.setenv("TIDYSIM_DATABASE_URL", settings.database_url)
    monkeypatch.setenv("TIDYSIM_DATA_DIR", str(settings.data_dir))
    get_settings.cache_clear()
    try:
        assert main(["models", "list", "--study", "sim"]) == 0
        listed = capsys.readouterr().out.splitlines()
        assert listed[0].startswith("* v1") and "Mean-Position" in listed[0] and "NeatNet" in listed[1]
        assert post(client, admin, examples=EXAMPLES, target={"scene": "dining"}).json()["model_version"] == 1
        assert main(["models", "activate", "--study", "sim", "--version", "2"]) == 0
        assert "v2 (NeatNet) is active" in capsys.readouterr().out
        assert post(client, admin, examples=EXAMPLES, target={"scene": "dining"}).json()["method"] == "NeatNet"
        assert main(["models", "activate", "--study", "sim", "--version", "7"]) == 2
        assert "no model version 7" in capsys.readouterr().err
    finally:
        get_settings.cache_clear()


# --- a robot's own scenes: completing a partly observed table, inline examples, k, names ----------

DESK = {
    "surface": [1.4, 0.7],
    "objects": [
        {"name": "computer keyboard", "size": [0.44, 0.14, 0.03], "x": -0.3, "y": -0.1},
        {"name": "coffee mug", "size": [0.09, 0.09, 0.1], "x": 0.4, "y": 0.2, "yaw": 0.5},
        {"name": "teacup"},
        {"name": "Rubik's cube", "size": [0.06, 0.06, 0.06]},
    ],
}
MUG = (0.4, 0.2)


def ask(http, **body):
    r = http.post("/predict", json={"study": "sim", **body})
    assert r.status_code == 200, r.text
    return {p["name"]: p for p in r.json()["poses"]}, r.json()


@pytest.fixture
def http(live_server, admin: dict, served: dict):
    """A client of the real server (uvicorn on a loopback port) with the fitted versions registered."""

    with httpx.Client(base_url=live_server.url, headers=admin, timeout=60) as client:
        yield client


def test_robot_completes_a_partly_observed_table(http) -> None:
    """An inline target with two objects observed where they belong: every method that places
    objects relative to the user's predicts the other two, each in its own way."""
    for method in ["Nearest-Neighbour", "Weighted-kNN-Regression", "Mean-With-Offset", "NeatNet"]:
        poses, body = ask(http, method=method, target=DESK)
        assert list(poses) == ["teacup", "Rubik's cube"], method  # observed objects are not repeated
        assert [p["object"] for p in body["poses"]] == ["teacup", "rubik_s_cube"] and body["approximated"] == []
        if method != "NeatNet":  # the baselines place next to / between observed objects: on the desk
            assert all(abs(p["x"]) <= 0.7 and abs(p["y"]) <= 0.35 for p in poses.values()), (method, poses)
    nearest, _ = ask(http, method="Nearest-Neighbour", target=DESK)
    assert nearest["teacup"]["y"] == pytest.approx(MUG[1])  # beside the mug, its nearest word
    assert abs(nearest["teacup"]["x"] - MUG[0]) == pytest.approx(0.09 / 2 + 0.1 / 2)
    one, _ = ask(http, method="Weighted-kNN-Regression", k=1, target=DESK)
    assert (one["teacup"]["x"], one["teacup"]["y"]) == pytest.approx(MUG, abs=1e-6)
    two, _ = ask(http, method="Weighted-kNN-Regression", k=2, target=DESK)
    assert -0.3 < two["teacup"]["x"] < MUG[0] - 1e-3  # pulled towards the keyboard
    offset, _ = ask(http, method="Mean-With-Offset", target=DESK)
    assert abs(complex(offset["teacup"]["x"] - 0.05, offset["teacup"]["y"] - 0.05)) == pytest.approx(0.1 * 2**0.5 / 2, rel=1e-3)
    moved = {**DESK, "objects": [{**o, "x": -o["x"]} if "x" in o else o for o in DESK["objects"]]}
    a, _ = ask(http, method="NeatNet", target=DESK)
    b, _ = ask(http, method="NeatNet", target=moved)
    # the mirror probe: NeatNet reads the observed objects (the paper's decoder moved none by 1 cm)
    assert max(abs(a[n]["x"] - b[n]["x"]) for n in a) > 0.01
    r = http.post("/predict", json={"study": "sim", "method": "Mean-Position", "target": DESK})
    assert r.status_code == 422 and "cannot answer" in r.text  # no training data for this table


def test_stored_scene_is_completed_from_its_observed_objects(http) -> None:
    observed = EXAMPLES[0]["placements"]
    target = {"scene": "dining", "placements": observed}
    _, body = ask(http, method="Weighted-kNN-Regression", k=1, target=target)
    assert [p["object"] for p in body["poses"]] == ["spoon", "glass", "napkin", "bowl", "salt", "pepper"]
    spots = {(p["x"], p["y"]) for p in observed}
    assert all((p["x"], p["y"]) in spots for p in body["poses"])  # k = 1 copies its nearest object's spot
    _, neatnet = ask(http, method="NeatNet", target=target)
    assert [p["object"] for p in neatnet["poses"]] == [p["object"] for p in body["poses"]]


def test_inline_example_scenes_serve_the_methods_that_need_names_and_positions(http) -> None:
    """A robot's earlier observation of another table (surface + named objects + poses) is an
    example: kNN-Scene-Projection projects it onto the target, NeatNet encodes it."""
    seen = {
        "surface": [1.2, 0.8],
        "objects": [
            {"name": "dinner plate", "x": 0.0, "y": -0.15},
            {"name": "fork", "x": -0.2, "y": -0.15, "yaw": 1.5},
            {"name": "drinking glass", "x": 0.25, "y": 0.1},
        ],
    }
    target = {"objects": [{"name": "plate"}, {"name": "wine glass"}], "surface": [1.2, 0.8]}
    projected, _ = ask(http, method="kNN-Scene-Projection", k=1, examples=[seen], target=target)
    assert (projected["plate"]["x"], projected["plate"]["y"]) == pytest.approx((0.0, -0.15), abs=1e-6)
    assert (projected["wine glass"]["x"], projected["wine glass"]["y"]) == pytest.approx((0.25, 0.1), abs=1e-6)
    mirrored = {**seen, "objects": [{**o, "x": -o["x"]} for o in seen["objects"]]}
    # NeatNet answers only from an example it could encode (else "cannot answer"), and the user
    # vector follows it (a 40-epoch network moves little, but deterministically)
    a, _ = ask(http, method="NeatNet", examples=[seen], target=target)
    b, _ = ask(http, method="NeatNet", examples=[mirrored], target=target)
    assert a != b
    r = http.post("/predict", json={"study": "sim", "method": "Nearest-Neighbour", "examples": [seen], "target": target})
    assert r.status_code == 422 and "cannot answer" in r.text  # it needs observed objects of the target itself


def test_names_are_approximated_and_listed_and_only_a_name_without_any_usable_word_fails(http) -> None:
    target = {
        "objects": [
            {"name": "airpods case", "x": 0.1, "y": 0.1},
            {"name": "Coffee-Mug"},
            {"name": "cofee cup"},
            {"name": "cofee"},
        ],
        "surface": [1.2, 0.8],
    }
    poses, body = ask(http, method="NeatNet", examples=EXAMPLES, target=target)
    assert list(poses) == ["Coffee-Mug", "cofee cup", "cofee"]
    listed = {a["name"]: a for a in body["approximated"]}
    assert set(listed) == {"airpods case", "cofee cup", "cofee"}  # the observed object's name too
    assert listed["airpods case"] == {"name": "airpods case", "unknown": ["airpods"], "used": ["case"], "fallback": "other words"}
    assert listed["cofee"]["fallback"] == "subword" and listed["cofee"]["used"][0] == "coffee"
    bad = {"objects": [{"name": "mug"}, {"name": "qwxv zzkj"}]}
    r = http.post("/predict", json={"study": "sim", "method": "NeatNet", "examples": EXAMPLES, "target": bad})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "target", "objects", 1, "name"]
    assert "'qwxv zzkj'" in r.json()["detail"][0]["msg"] and "no usable word" in r.json()["detail"][0]["msg"]
    seen = {"objects": [{"name": "plate", "x": 0, "y": 0}, {"name": "  --  ", "x": 0.1, "y": 0}]}
    r = http.post("/predict", json={"study": "sim", "method": "NeatNet", "examples": [seen], "target": {"scene": "dining"}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "examples", 0, "objects", 1, "name"]


@pytest.mark.parametrize(
    ("body", "loc", "words"),
    [
        ({"target": {"objects": [{"name": "mug", "x": 0.1}]}}, ["body", "target", "objects", 0], "both x and y"),
        ({"examples": [{"objects": [{"name": "mug"}]}], "target": {"scene": "dining"}}, ["body", "examples", 0], "x and y"),
        (
            {"examples": [{"scene": "dining", "objects": [{"name": "mug", "x": 0, "y": 0}]}], "target": {"scene": "dining"}},
            ["body", "examples", 0],
            "scene and placements",
        ),
        (
            {"target": {"objects": [{"name": "mug", "x": 0.9, "y": 0.0}, {"name": "pen"}]}},
            ["body", "target", "objects", 0, "x"],
            "outside the surface",
        ),
        ({"target": {"objects": [{"name": "mug", "x": 0.1, "y": 0.0}]}}, ["body", "target"], "nothing to predict"),
        (
            {"target": {"objects": [{"name": "Coffee Mug"}, {"name": "coffee-mug"}]}},
            ["body", "target", "objects", 1, "name"],
            "twice",
        ),
        (
            {"target": {"scene": "dining", "placements": [{"object": "teapot", "x": 0, "y": 0}]}},
            ["body", "target", "placements", 0, "object"],
            "teapot",
        ),
        (
            {"target": {"objects": [{"name": "mug"}], "placements": [{"object": "mug", "x": 0, "y": 0}]}},
            ["body", "target", "placements"],
            "go with target.scene",
        ),
        ({"method": "NeatNet", "k": 2, "examples": EXAMPLES, "target": {"scene": "office"}}, ["body", "k"], "no option k"),
        (
            {"method": "Weighted-kNN-Regression", "k": 0, "target": {"scene": "dining"}},
            ["body", "k"],
            "greater than or equal to 1",
        ),
    ],
)
def test_bad_robot_requests_are_clear(client: TestClient, admin: dict, served: dict, body: dict, loc: list, words: str) -> None:
    r = post(client, admin, **body)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"][0]
    assert detail["loc"] == loc and words.lower() in detail["msg"].lower(), detail


def test_models_fit_sets_k(settings, client: TestClient, admin: dict, served: dict, monkeypatch, capsys) -> None:
    """`tidysim models fit --set k=1` stores a kNN method answering with one neighbour; a setting
    the method does not have is refused by name."""

    monkeypatch.setenv("TIDYSIM_DATABASE_URL", settings.database_url)
    monkeypatch.setenv("TIDYSIM_DATA_DIR", str(settings.data_dir))
    get_settings.cache_clear()
    try:
        assert (
            main(["models", "fit", "--study", "sim", "--method", "Weighted-kNN-Regression", "--set", "k=1", "--test", "3"]) == 0
        )
        assert "fitted Weighted-kNN-Regression" in capsys.readouterr().out
        r = post(client, admin, method="Weighted-kNN-Regression", target=DESK)  # the newest version: k = 1
        teacup = next(p for p in r.json()["poses"] if p["name"] == "teacup")
        assert (teacup["x"], teacup["y"]) == pytest.approx(MUG, abs=1e-6)
        assert main(["models", "fit", "--study", "sim", "--method", "Mean-With-Offset", "--set", "k=1"]) == 2
        assert "Mean-With-Offset takes no settings" in capsys.readouterr().err
        assert main(["models", "fit", "--study", "sim", "--method", "Weighted-kNN-Regression", "--set", "k=0"]) == 2
        assert "k must be a whole number of at least 1" in capsys.readouterr().err
    finally:
        get_settings.cache_clear()


# --- the target's surface, trained scenes sent inline, the version's word vectors ----------------


def on_the_surface(pose: dict, size: tuple, surface: tuple) -> bool:
    """The footprint (size at the pose's yaw) lies on the surface."""

    c, s = abs(math.cos(pose["yaw"])), abs(math.sin(pose["yaw"]))
    hx, hy = (c * size[0] + s * size[1]) / 2, (s * size[0] + c * size[1]) / 2
    return abs(pose["x"]) + hx <= surface[0] / 2 + 1e-6 and abs(pose["y"]) + hy <= surface[1] / 2 + 1e-6


def test_inline_answers_stay_on_the_target_surface_and_objects_that_cannot_fit_are_a_422(http) -> None:
    """A small shelf with its objects observed at the edges: every method's answer has each
    footprint on the surface (Weighted-kNN with k = 1 would put the teacup on the small mug's spot,
    half over the edge); objects whose footprints cannot fit are a 422 saying so."""
    surface = (0.4, 0.3)
    shelf = {
        "surface": list(surface),
        "objects": [
            {"name": "coffee mug", "size": [0.01, 0.01, 0.1], "x": 0.19, "y": 0.1},
            {"name": "computer keyboard", "size": [0.3, 0.1, 0.03], "x": -0.05, "y": -0.09},
            {"name": "teacup", "size": [0.1, 0.1, 0.08]},
            {"name": "pencil case", "size": [0.2, 0.06, 0.04]},
            {"name": "Rubik's cube", "size": [0.06, 0.06, 0.06]},
        ],
    }
    sizes = {o["name"]: o["size"] for o in shelf["objects"]}
    for method in ["Nearest-Neighbour", "Weighted-kNN-Regression", "Mean-With-Offset", "NeatNet"]:
        poses, _ = ask(http, method=method, examples=EXAMPLES, target=shelf)
        assert list(poses) == ["teacup", "pencil case", "Rubik's cube"], method
        assert all(on_the_surface(p, sizes[name], surface) for name, p in poses.items()), (method, poses)
    copied, _ = ask(http, method="Weighted-kNN-Regression", k=1, target=shelf)
    teacup = (copied["teacup"]["x"], copied["teacup"]["y"])
    assert teacup == pytest.approx((surface[0] / 2 - 0.05, 0.1))  # moved back onto the shelf

    crowded = {
        "surface": [0.5, 0.5],
        "objects": [{"name": n, "size": [0.3, 0.3, 0.1]} for n in ["box", "bin", "crate", "basket"]],
    }
    r = http.post("/predict", json={"study": "sim", "method": "NeatNet", "examples": EXAMPLES, "target": crowded})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "target", "objects"]
    assert "cannot all fit" in r.json()["detail"][0]["msg"] and "0.36 m^2" in r.json()["detail"][0]["msg"]
    too_long = {"surface": [0.8, 0.5], "objects": [{"name": "mug"}, {"name": "ironing board", "size": [1.2, 0.4, 0.05]}]}
    r = http.post("/predict", json={"study": "sim", "method": "NeatNet", "examples": EXAMPLES, "target": too_long})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "target", "objects", 1, "size"]
    assert "does not fit" in r.json()["detail"][0]["msg"]


def test_neatnet_answers_keep_clear_of_the_observed_objects_and_of_each_other(http) -> None:
    """A table with a plate, a bowl and a jug on it (the decoder puts the cup where the plate is):
    NeatNet's answers for the cups overlap no observed footprint, nor each other, by more than
    model.placement.SLACK."""
    table = {
        "surface": [1.2, 0.8],
        "objects": [
            {"name": "dinner plate", "size": [0.26, 0.26, 0.02], "x": 0.35, "y": 0.2},
            {"name": "soup bowl", "size": [0.2, 0.2, 0.08], "x": -0.35, "y": 0.2},
            {"name": "water jug", "size": [0.16, 0.16, 0.25], "x": 0.0, "y": 0.0},
            {"name": "coffee cup", "size": [0.12, 0.12, 0.1]},
            {"name": "water glass", "size": [0.08, 0.08, 0.12]},
            {"name": "teacup", "size": [0.12, 0.12, 0.08]},
        ],
    }
    boxes = [footprint_box(o, o) for o in table["objects"] if "x" in o]
    poses, _ = ask(http, method="NeatNet", examples=EXAMPLES, target=table)
    sizes = {o["name"]: o["size"] for o in table["objects"]}
    answered = [footprint_box(p, {"size": sizes[name]}) for name, p in poses.items()]
    assert all(on_the_surface(p, sizes[name], (1.2, 0.8)) for name, p in poses.items()), poses
    everything = boxes + answered
    clashes = [
        (i, j)
        for i in range(len(everything))
        for j in range(len(boxes), len(everything))
        if i < j and overlap(everything[i], everything[j])
    ]
    assert not clashes, (poses, clashes)


def footprint_box(pose: dict, obj: dict) -> tuple[float, float, float, float]:
    c, s = abs(math.cos(pose.get("yaw", 0.0))), abs(math.sin(pose.get("yaw", 0.0)))
    size = obj["size"]
    return pose["x"], pose["y"], (c * size[0] + s * size[1]) / 2, (s * size[0] + c * size[1]) / 2


def overlap(a: tuple, b: tuple) -> bool:
    return abs(a[0] - b[0]) < a[2] + b[2] - SLACK - 1e-6 and abs(a[1] - b[1]) < a[3] + b[3] - SLACK - 1e-6


def test_neatnet_scales_an_inline_target_by_its_own_surface(http) -> None:
    """The same table at half the size, its observed objects at half the distances from the
    centre: NeatNet sees the same normalised scene and answers at half the distances (an unknown
    scene is scaled by its surface's half-diagonal, not by the largest trained scene). Footprints
    of 0.1 mm, so that keeping the answers clear of the observed objects (model.placement) moves
    them by no more (the decoder puts the teacup on the mug's spot)."""

    def table(factor: float) -> dict:
        return {
            "surface": [1.2 * factor, 0.8 * factor],
            "objects": [
                {"name": "coffee mug", "size": [0.0001, 0.0001, 0.1], "x": 0.3 * factor, "y": 0.2 * factor},
                {"name": "notebook", "size": [0.0001, 0.0001, 0.02], "x": -0.2 * factor, "y": -0.1 * factor},
                {"name": "teacup", "size": [0.0001, 0.0001, 0.08]},
                {"name": "pen", "size": [0.0001, 0.0001, 0.01]},
            ],
        }

    full, _ = ask(http, method="NeatNet", examples=EXAMPLES, target=table(1.0))
    half, _ = ask(http, method="NeatNet", examples=EXAMPLES, target=table(0.5))
    for name in ["teacup", "pen"]:
        # (within the footprints: an answer on the mug's very spot is moved beside it, by 0.1 mm)
        assert (half[name]["x"], half[name]["y"]) == pytest.approx((full[name]["x"] / 2, full[name]["y"] / 2), abs=2e-4), name
        assert half[name]["yaw"] == pytest.approx(full[name]["yaw"], abs=1e-5)


def test_an_inline_target_that_is_a_trained_scene_is_answered_as_that_scene(http) -> None:
    """The dining table sent by names and surface (objects in another order, names in other case)
    gets the stored scene's answer - its normalisation, and NeatNet's shrinkage towards the user's
    example of it - and Mean-Position, which needs the scene's training data, answers it too; the
    answer keeps the ids and names asked with."""
    names = {
        "plate": "Dinner Plate",
        "fork": "fork",
        "knife": "knife",
        "cup": "coffee cup",
        "spoon": "spoon",
        "glass": "water glass",
        "napkin": "napkin",
        "bowl": "soup bowl",
        "salt": "salt shaker",
        "pepper": "pepper shaker",
    }
    observed = {p["object"]: p for p in EXAMPLES[0]["placements"]}
    inline = {
        "surface": [1.2, 0.8],
        "objects": [
            {
                "name": names[o],
                **({"x": observed[o]["x"], "y": observed[o]["y"], "yaw": observed[o].get("yaw", 0.0)} if o in observed else {}),
            }
            for o in reversed(list(names))
        ],
    }
    for method in ["NeatNet", "Mean-Position", "Weighted-kNN-Regression"]:
        _, stored = ask(
            http, method=method, examples=EXAMPLES, target={"scene": "dining", "placements": EXAMPLES[0]["placements"]}
        )
        _, sent = ask(http, method=method, examples=EXAMPLES, target=inline)
        by_id = {p["object"]: p for p in stored["poses"]}
        assert [p["name"] for p in sent["poses"]] == [names[o] for o in reversed(list(names)) if o not in observed], method
        for p in sent["poses"]:
            want = by_id[next(o for o, n in names.items() if n == p["name"])]
            assert (p["x"], p["y"], p["yaw"]) == pytest.approx((want["x"], want["y"], want["yaw"]), abs=1e-6), (method, p)
        assert sent["poses"][0]["object"] == "pepper_shaker"  # the slug of the name, as for any inline object
    other = {**inline, "surface": [1.2, 0.7]}  # another surface: not that scene
    r = http.post("/predict", json={"study": "sim", "method": "Mean-Position", "examples": EXAMPLES, "target": other})
    assert r.status_code == 422 and "cannot answer" in r.text


@pytest.fixture(scope="module")
def phrase_fitted(tmp_path_factory, fitted: dict) -> Path:
    """NeatNet trained with the phrase backend (all-minilm-l6-v2) while the process's configured
    word vectors are GloVe, saved as a method file."""

    work = tmp_path_factory.mktemp("phrases")
    before = embeddings.SETTINGS.source
    embeddings.configure("all-minilm-l6-v2", embeddings.SETTINGS.cache_dir)
    try:
        method, _ = fit_method(
            fitted["dataset"], "NeatNet", SCENES, n_test=3, seed=0, epochs=10, work_dir=work / "net", overrides={"lr": 0.02}
        )
    finally:
        embeddings.configure(before, embeddings.SETTINGS.cache_dir)
    assert method.trained.words.source == "all-minilm-l6-v2" and embeddings.SETTINGS.source != "all-minilm-l6-v2"
    save_method(method, work / "NeatNet.pt")
    return work / "NeatNet.pt"


def test_names_are_checked_with_the_versions_word_vectors(settings, http, phrase_fitted: Path) -> None:
    """A version trained with the phrase backend is asked with its own embedder: no name is
    approximated (the phrase model reads word pieces) and a name of no known word is placed;
    the GloVe version of the same study, on the same server, approximates and refuses them."""
    with session_scope(settings) as session:
        row = model_registry.register_version(
            session, crud.get_study(session, "sim"), phrase_fitted, settings.data_dir / "models"
        )
        version = row.version
    target = {
        "objects": [{"name": "airpods case", "x": 0.1, "y": 0.1}, {"name": "cofee"}, {"name": "qwxv zzkj"}],
        "surface": [1.2, 0.8],
    }
    body = {"study": "sim", "method": "NeatNet", "examples": EXAMPLES, "target": target}
    r = http.post("/predict", json=body)  # the newest NeatNet version: the phrase one
    assert r.status_code == 200, r.text
    assert r.json()["model_version"] == version and r.json()["approximated"] == []
    assert [p["name"] for p in r.json()["poses"]] == ["cofee", "qwxv zzkj"]
    with session_scope(settings) as session:
        model_registry.activate_version(session, crud.get_study(session, "sim"), 2)  # the GloVe NeatNet
    r = http.post("/predict", json={**body, "method": None})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "target", "objects", 2, "name"]
    r = http.post("/predict", json={**body, "method": None, "target": {**target, "objects": target["objects"][:2]}})
    assert r.status_code == 200 and r.json()["model_version"] == 2
    assert {a["name"] for a in r.json()["approximated"]} == {"airpods case", "cofee"}


def test_a_request_whose_answer_fails_does_not_stop_the_service(
    client: TestClient, admin: dict, served: dict, monkeypatch
) -> None:
    """An error while one request's answer is built goes to that request (a 500 naming nothing
    internal), and the prediction thread goes on answering the next ones."""
    real, calls = predict.answer, []

    def failing(prepared, poses):
        calls.append(prepared)
        if len(calls) == 1:
            raise RuntimeError("an answer that cannot be built")
        return real(prepared, poses)

    monkeypatch.setattr(predict, "answer", failing)
    tolerant = TestClient(client.app, raise_server_exceptions=False)  # the app's own 500, as a robot gets it
    r = post(tolerant, admin, examples=EXAMPLES, target={"scene": "dining"})
    assert r.status_code == 500 and "cannot be built" not in r.text
    for _ in range(2):
        r = post(tolerant, admin, examples=EXAMPLES, target={"scene": "dining"})
        assert r.status_code == 200, r.text
