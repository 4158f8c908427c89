"""The rating study's server side: rounds (REST and CLI), the blinded rater API (order, autosave
seq, going back, submit), results (mean +- sd per method x scene, NeatNet vs Pose-Graph), CSV,
and a simulated round through the same API."""

from __future__ import annotations

import csv
import io
import json
import os
import statistics
from collections import defaultdict

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from model.experiments.data import GroundTruth
from model.methods.base import Pose, available_methods, save_method
from server import crud, datasets, model_registry, ratings
from server import models as m
from server.cli import main
from server.client import Client
from server.config import get_settings
from server.db import engine_for, session_scope
from server.model_commands import fit_method
from server.rating_commands import simulate_raters
from server.schemas import RatingRoundIn, RatingRoundOut
from sim_scenes.schema import Scene
from sim_scenes.simulated import save_truth, simulate_dataset

SCENES = ["dining", "office"]
KNOWN = ["known-scene"]
_generated: dict[tuple, dict] = {}


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict:
    """A simulated study of real scenes with its truth sidecar, and a NeatNet fitted once."""

    work = tmp_path_factory.mktemp("rating")
    dataset, truth = simulate_dataset("sim", SCENES, 12, seed=1)
    save_truth(truth, work / "truth.json")
    method, split = fit_method(
        dataset, "NeatNet", SCENES, n_test=3, seed=0, epochs=20, work_dir=work / "nn", overrides={"lr": 0.02}
    )
    save_method(method, work / "neatnet.pt")
    baseline, _ = fit_method(dataset, "Mean-Position", SCENES, n_test=3, seed=0, epochs=None, work_dir=work / "mp")
    save_method(baseline, work / "mean.pt")
    return {
        "dataset": dataset,
        "truth": work / "truth.json",
        "neatnet": work / "neatnet.pt",
        "mean": work / "mean.pt",
        "test_ids": split.test_ids,
    }


@pytest.fixture
def served(settings, trained: dict, monkeypatch) -> dict:
    """The study imported, NeatNet as v1 (active, with its test split), Mean-Position as v2.
    Generation (fitting every baseline) is deterministic, so it runs once per input for the module:
    the tests here are about storing, blinding and aggregating."""
    with session_scope(settings) as session:
        datasets.import_dataset(session, trained["dataset"])
        study = crud.get_study(session, "sim")
        store = settings.data_dir / "models"
        model_registry.register_version(
            session, study, trained["neatnet"], store, activate=True, metrics={"test_participants": trained["test_ids"]}
        )
        model_registry.register_version(session, study, trained["mean"], store)
    real_generate = ratings.generate

    def cached(study, neatnet, model_scenes, experiments, seed):
        key = (tuple(study.test_ids), tuple(model_scenes), tuple(experiments), seed)
        if key not in _generated:
            _generated[key] = real_generate(study, neatnet, model_scenes, experiments, seed)
        return _generated[key]

    monkeypatch.setattr(ratings, "generate", cached)
    # Generated here, not in a background process (tests/server/test_jobs.py covers that one), so
    # the cache above is used.
    monkeypatch.setattr(ratings, "run_in_background", lambda fn, *args: fn(*args))
    return trained


def create(client: TestClient, admin: dict, name: str = "r1", **body) -> dict:
    r = client.post("/api/studies/sim/rating-rounds", json={"name": name, "experiments": KNOWN, **body}, headers=admin)
    assert r.status_code == 201, r.text
    return r.json()


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def stored_items(settings, round_name: str) -> dict[str, list[m.RatingItem]]:
    """rater public id -> their items in order, with the method (what raters never see)."""
    with session_scope(settings) as session:
        round_ = ratings.get_round(session, crud.get_study(session, "sim"), round_name)
        rows = session.execute(
            select(m.Rater.public_id, m.RatingItem)
            .join(m.RatingItem, m.RatingItem.rater_id == m.Rater.id)
            .where(m.Rater.round_id == round_.id)
            .order_by(m.RatingItem.position)
        ).all()
        out: dict[str, list] = defaultdict(list)
        for rater_id, item in rows:
            session.expunge(item)
            out[rater_id].append(item)
        return out


def rate_all(client: TestClient, rater: dict, value) -> dict[str, float]:
    listing = client.get("/api/rater/items", headers=bearer(rater["token"])).json()
    given = {}
    for item in listing["items"]:
        given[item["item_id"]] = value(item)
        r = client.put(
            f"/api/rater/items/{item['item_id']}",
            json={"seq": item["seq"] + 1, "rating": given[item["item_id"]]},
            headers=bearer(rater["token"]),
        )
        assert r.status_code == 200 and r.json()["applied"], r.text
    return given


# --- creating rounds ---------------------------------------------------------------------------


def test_round_over_rest_generates_every_compared_method(client: TestClient, admin: dict, settings, served: dict) -> None:
    out = create(client, admin)
    assert out["model_version"] == 1 and {r["participant_id"] for r in out["raters"]} == set(served["test_ids"])
    items = stored_items(settings, "r1")
    with session_scope(settings) as session:
        scene_ids = {s.id: s.scene_id for s in session.scalars(select(m.SceneDefinition))}
    for rater in out["raters"]:
        mine = items[rater["rater_id"]]
        assert rater["items"] == len(mine) and [i.position for i in mine] == list(range(len(mine)))
        assert rater["url"] == f"http://testserver/rate#{rater['token']}"  # no TIDYSIM_PUBLIC_URL: the request's address
        cells = {(i.experiment, scene_ids[i.scene_pk], i.method) for i in mine}
        assert len(cells) == len(mine)  # one arrangement per method and scene
        assert cells == {("known-scene", s, meth) for s in SCENES for meth in ratings.METHODS["known-scene"]}
        assert all(len(i.poses) >= 9 for i in mine)


def test_round_errors_are_clear(client: TestClient, admin: dict, served: dict) -> None:
    create(client, admin, "taken", participants=[served["test_ids"][0]])
    cases = [
        ({"name": "taken"}, 409, "study 'sim' already has a rating round named 'taken'"),
        ({"name": "r2", "model_version": 2}, 422, "needs a NeatNet model"),
        ({"name": "r3", "participants": ["sim-nobody"]}, 422, "sim-nobody"),
        ({"name": "r4", "model_version": 9}, 404, "no model version 9"),
    ]
    for body, code, words in cases:
        r = client.post("/api/studies/sim/rating-rounds", json={"experiments": KNOWN, **body}, headers=admin)
        assert r.status_code == code and words in r.text, r.text
    assert client.post("/api/studies/sim/rating-rounds", json={"name": "r5"}).status_code == 401


def test_round_from_a_session_bound_to_a_connection(settings, served: dict) -> None:
    """The background generation gets the database's URL also from a session bound to a
    connection (a Connection has no url of its own: its engine has)."""
    with engine_for(settings.database_url).connect() as connection, Session(bind=connection) as session:
        body = RatingRoundIn(name="bound", experiments=["known-scene"], participants=[served["test_ids"][0]])
        out = ratings.create_round(session, crud.get_study(session, "sim"), body, "test")
    assert [r.participant_id for r in out.raters] == [served["test_ids"][0]] and out.raters[0].items > 0


def test_round_over_the_cli(cli_env, served: dict, capsys) -> None:
    rater = served["test_ids"][1]
    niceness = os.nice(0)
    command = ["ratings", "create", "--study", "sim", "--name", "cli-round"]
    assert main([*command, "--participants", rater, "--experiments", "known-scene"]) == 0
    assert os.nice(0) == niceness  # generation yields the CPU in a process of its own, never the caller's
    printed = capsys.readouterr().out
    assert "1 raters, 10 arrangements" in printed and f"participant {rater}: http://" in printed and "/rate#tsr_" in printed
    assert main(["ratings", "create", "--study", "sim", "--name", "cli-round"]) == 2
    assert "study 'sim' already has a rating round named 'cli-round'" in capsys.readouterr().err

    argv = ["ratings", "create", "--study", "sim", "--name", "cli-sim", "--experiments", "known-scene", "--simulate"]
    assert main(argv + ["--truth", str(served["truth"])]) == 0
    assert "simulated raters answered" in capsys.readouterr().out
    assert main(["ratings", "results", "--name", "cli-sim", "--format", "json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["raters_finished"] == 3 and {c["n"] for c in result["cells"]} == {3}
    assert main(argv[:5] + ["cli-sim-2", "--simulate"]) == 2  # no truth sidecar at the default place
    assert "no ground-truth sidecar" in capsys.readouterr().err
    assert main(["ratings", "results", "--name", "cli-sim-2"]) == 2  # and nothing was stored


@pytest.fixture
def cli_env(settings, monkeypatch):
    monkeypatch.setenv("TIDYSIM_DATABASE_URL", settings.database_url)
    monkeypatch.setenv("TIDYSIM_DATA_DIR", str(settings.data_dir))
    get_settings.cache_clear()
    yield settings
    get_settings.cache_clear()


# --- what raters see ---------------------------------------------------------------------------


def test_raters_never_see_a_method(client: TestClient, admin: dict, served: dict) -> None:
    names = [n.lower() for n in available_methods()]
    assert "neatnet" in names and "pose-graph" in names
    out = create(client, admin)
    for rater in out["raters"]:
        headers = bearer(rater["token"])
        listing = client.get("/api/rater/items", headers=headers)
        texts = [listing.text]
        for item in listing.json()["items"]:
            assert set(item) == {"item_id", "position", "scene", "placements", "rating", "seq"}
            texts.append(client.put(f"/api/rater/items/{item['item_id']}", json={"seq": 1, "rating": 5}, headers=headers).text)
        texts.append(client.post("/api/rater/submit", headers=headers).text)
        texts.append(client.get("/api/rater/items", headers=headers).text)
        for text in texts:
            assert not [n for n in names if n in text.lower()], text[:300]
    assert client.get("/api/rater/items", headers=bearer("tsr_wrong")).status_code == 401
    assert client.get("/api/rater/items", headers=admin).status_code == 401  # a researcher key is not a rater


def test_order_is_shuffled_per_rater(client: TestClient, admin: dict, settings, served: dict) -> None:
    """Same participant in two rounds with different seeds, and different raters in one round:
    the order of (scene, method) differs, so position says nothing about the method."""
    pid = served["test_ids"][0]
    create(client, admin, "seed0", participants=[pid], seed=0)
    create(client, admin, "seed1", participants=[pid], seed=1)
    order = {
        name: [(i.scene_pk, i.method) for i in next(iter(stored_items(settings, name).values()))] for name in ("seed0", "seed1")
    }
    assert sorted(order["seed0"]) == sorted(order["seed1"]) and order["seed0"] != order["seed1"]
    both = create(client, admin, "both", participants=served["test_ids"][:2], seed=0)
    lists = stored_items(settings, "both")
    methods = [[i.method for i in lists[r["rater_id"]]] for r in both["raters"]]
    assert methods[0] != methods[1]
    generation_order = [meth for _ in SCENES for meth in ratings.METHODS["known-scene"]]
    assert all(ms != generation_order for ms in methods)


# --- autosave, going back, submitting ------------------------------------------------------------


def test_rating_autosave_is_idempotent_by_seq(client: TestClient, admin: dict, served: dict) -> None:
    rater = create(client, admin, participants=[served["test_ids"][0]])["raters"][0]
    headers = bearer(rater["token"])
    item = client.get("/api/rater/items", headers=headers).json()["items"][0]
    path = f"/api/rater/items/{item['item_id']}"
    assert item["rating"] is None and item["seq"] == 0
    assert client.put(path, json={"seq": 2, "rating": 7}, headers=headers).json() == {
        "item_id": item["item_id"],
        "seq": 2,
        "rating": 7.0,
        "applied": True,
    }
    replay = client.put(path, json={"seq": 2, "rating": 3}, headers=headers).json()
    late = client.put(path, json={"seq": 1, "rating": 1}, headers=headers).json()
    assert (replay["applied"], replay["rating"], late["applied"], late["rating"]) == (False, 7.0, False, 7.0)
    assert client.put(path, json={"seq": 3, "rating": 4.5}, headers=headers).json()["applied"]
    again = client.get("/api/rater/items", headers=headers).json()["items"][0]
    assert (again["rating"], again["seq"]) == (4.5, 3)
    for bad in ({"seq": 4, "rating": 10.5}, {"seq": 4, "rating": -1}, {"seq": 0, "rating": 5}, {"seq": 4}):
        assert client.put(path, json=bad, headers=headers).status_code == 422
    assert client.put("/api/rater/items/i_nosuch", json={"seq": 1, "rating": 1}, headers=headers).status_code == 404


def test_a_huge_seq_cannot_lock_a_rating(client: TestClient, admin: dict, served: dict) -> None:
    """A rater token sending the schema's largest seq is refused, so its own client can still rate."""
    rater = create(client, admin, participants=[served["test_ids"][0]])["raters"][0]
    headers = bearer(rater["token"])
    item = client.get("/api/rater/items", headers=headers).json()["items"][0]
    path = f"/api/rater/items/{item['item_id']}"
    locked = client.put(path, json={"seq": 2**31 - 1, "rating": 1}, headers=headers)
    assert locked.status_code == 409 and "continue from 1" in locked.json()["detail"]
    assert client.put(path, json={"seq": 1, "rating": 8}, headers=headers).json()["applied"]


def test_go_back_and_change_then_submit(client: TestClient, admin: dict, served: dict) -> None:
    rater = create(client, admin, participants=[served["test_ids"][0]])["raters"][0]
    headers = bearer(rater["token"])
    items = client.get("/api/rater/items", headers=headers).json()["items"]
    first, second = items[0]["item_id"], items[1]["item_id"]
    client.put(f"/api/rater/items/{first}", json={"seq": 1, "rating": 2}, headers=headers)
    client.put(f"/api/rater/items/{second}", json={"seq": 1, "rating": 9}, headers=headers)
    client.put(f"/api/rater/items/{first}", json={"seq": 2, "rating": 6}, headers=headers)  # back to the first
    now = {i["item_id"]: i["rating"] for i in client.get("/api/rater/items", headers=headers).json()["items"]}
    assert (now[first], now[second]) == (6.0, 9.0)

    refused = client.post("/api/rater/submit", headers=headers)
    assert refused.status_code == 409 and f"{len(items) - 2} arrangement(s) not yet rated" in refused.json()["detail"]
    assert client.get("/api/rater/items", headers=headers).json()["state"] != "finished"
    rate_all(client, rater, lambda item: 5.0)
    assert client.post("/api/rater/submit", headers=headers).json() == {"state": "finished"}
    assert client.post("/api/rater/submit", headers=headers).status_code == 200  # a retried submit is harmless
    late = client.put(f"/api/rater/items/{first}", json={"seq": 99, "rating": 1}, headers=headers)
    assert late.status_code == 409 and "already been submitted" in late.json()["detail"]


# --- results ---------------------------------------------------------------------------------


def test_results_reflect_exactly_the_ratings(client: TestClient, admin: dict, settings, served: dict, cli_env, capsys) -> None:
    out = create(client, admin)
    items = stored_items(settings, "r1")
    method_of = {i.public_id: i.method for its in items.values() for i in its}
    scene_of_item = {i.public_id: i.scene_pk for its in items.values() for i in its}
    with session_scope(settings) as session:
        scene_ids = {s.id: s.scene_id for s in session.scalars(select(m.SceneDefinition))}
    # Rater 0 likes NeatNet more than Pose-Graph, rater 1 the opposite, rater 2 rates only some.
    wishes = [{"NeatNet": 8.5, "Pose-Graph": 3.0}, {"NeatNet": 2.0, "Pose-Graph": 6.5}, {}]
    given: dict[str, float] = {}
    for k, (rater, likes) in enumerate(zip(out["raters"], wishes)):

        def value(item: dict, k: int = k, likes: dict = likes) -> float:
            return likes.get(method_of[item["item_id"]], float((k * 3 + item["position"]) % 11))

        if k < 2:
            given |= rate_all(client, rater, value)
            assert client.post("/api/rater/submit", headers=bearer(rater["token"])).status_code == 200
        else:
            first = client.get("/api/rater/items", headers=bearer(rater["token"])).json()["items"][0]
            client.put(f"/api/rater/items/{first['item_id']}", json={"seq": 1, "rating": 4.0}, headers=bearer(rater["token"]))
            given[first["item_id"]] = 4.0

    expected: dict[tuple, list[float]] = defaultdict(list)
    for item_id, rating in given.items():
        expected[("known-scene", scene_ids[scene_of_item[item_id]], method_of[item_id])].append(rating)
    result = client.get("/api/rating-rounds/r1/results", headers=admin).json()
    assert (result["raters"], result["raters_finished"]) == (3, 2)
    cells = {(c["experiment"], c["scene"], c["method"]): c for c in result["cells"]}
    assert set(cells) == set(expected)
    for key, values in expected.items():
        cell = cells[key]
        assert cell["n"] == len(values) and cell["mean"] == pytest.approx(statistics.fmean(values))
        assert cell["sd"] == pytest.approx(statistics.stdev(values) if len(values) > 1 else 0.0)
    assert result["neatnet_above_pose_graph"] == pytest.approx(0.5)

    table = client.get("/api/rating-rounds/r1/results?format=csv", headers=admin)
    assert table.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(table.text)))
    assert len(rows) == sum(len(v) for v in items.values())
    by_position = {(r["rater_id"], int(r["position"])): r for r in rows}
    for rater_id, its in items.items():
        for item in its:
            row = by_position[(rater_id, item.position)]
            assert row["method"] == item.method and row["scene"] == scene_ids[item.scene_pk]
            assert row["rating"] == ("" if item.public_id not in given else str(given[item.public_id]))

    assert (
        main_ok(["ratings", "results", "--name", "r1", "--format", "json"], capsys)
        and json.loads(capsys.readouterr().out) == result
    )
    assert main_ok(["ratings", "results", "--name", "r1"], capsys)
    text = capsys.readouterr().out
    neat = cells[("known-scene", "dining", "NeatNet")]
    assert "2/3 raters finished" in text and f"{neat['mean']:.2f} ± {neat['sd']:.2f}" in text
    assert "NeatNet above Pose-Graph (known scenes): 50%" in text
    assert main_ok(["ratings", "results", "--name", "r1", "--format", "csv"], capsys)
    assert capsys.readouterr().out == table.text
    assert client.get("/api/rating-rounds/nosuch/results", headers=admin).status_code == 404


def main_ok(argv: list[str], capsys) -> bool:
    return main(argv) == 0


def test_simulated_round_end_to_end(client: TestClient, admin: dict, settings, served: dict) -> None:
    """Simulated raters answer through the rater API (the proxy rating of their error against
    their noise-free ideal); results then hold every arrangement, and better arrangements of a
    rater get higher ratings."""

    out = RatingRoundOut.model_validate(create(client, admin, "sim-round"))
    simulate_raters(out, served["truth"], Client(client))
    result = client.get("/api/rating-rounds/sim-round/results", headers=admin).json()
    assert result["raters"] == result["raters_finished"] == 3
    assert {c["n"] for c in result["cells"]} == {3} and len(result["cells"]) == len(SCENES) * 5
    assert all(0 <= c["mean"] <= 10 for c in result["cells"]) and result["neatnet_above_pose_graph"] is not None
    truth = GroundTruth.load(served["truth"])
    for rater in out.raters:
        listing = client.get("/api/rater/items", headers=bearer(rater.token)).json()
        assert listing["state"] == "finished"

        scored = []
        for item in listing["items"]:
            ideal = truth.ideal(rater.participant_id, Scene.model_validate(item["scene"]))
            errors = [Pose(p["x"], p["y"]).distance(ideal[p["object"]]) for p in item["placements"] if p["object"] in ideal]
            scored.append((statistics.fmean(errors), item["rating"]))
        scored.sort()
        assert all(a[1] >= b[1] for a, b in zip(scored, scored[1:]))  # the proxy rating falls with the error


def test_one_round_name_in_two_studies(client: TestClient, admin: dict, settings, served: dict, cli_env, capsys) -> None:
    """Round names are unique within a study: a second study (its own participants, its own
    NeatNet version) creates a round of a name the first one uses, with a key that reaches only
    it; results are found within the study, and a name alone that two studies use is refused
    until the study is named (REST: the study's route; CLI: --study)."""

    create(client, admin, "r1", participants=[served["test_ids"][0]])
    renamed = {p.id: "two-" + p.id for p in served["dataset"].participants}
    copy = served["dataset"].model_copy(
        update={"participants": [p.model_copy(update={"id": renamed[p.id]}) for p in served["dataset"].participants]}
    )
    with session_scope(settings) as session:
        datasets.import_dataset(session, copy, "two")
        model_registry.register_version(
            session,
            crud.get_study(session, "two"),
            served["neatnet"],
            settings.data_dir / "models",
            activate=True,
            metrics={"test_participants": [renamed[i] for i in served["test_ids"]]},
        )
        two = {"Authorization": f"Bearer {crud.create_api_key(session, 'two only', ['two'])}"}
    body = {"name": "r1", "experiments": KNOWN, "participants": [renamed[served["test_ids"][1]]]}
    r = client.post("/api/studies/two/rating-rounds", json=body, headers=two)
    assert r.status_code == 201, r.text
    assert r.json()["study"] == "two" and [x["participant_id"] for x in r.json()["raters"]] == body["participants"]

    mine = client.get("/api/rating-rounds/r1/results", headers=two).json()  # the only r1 this key reaches
    assert mine == client.get("/api/studies/two/rating-rounds/r1/results", headers=admin).json()
    sims = client.get("/api/studies/sim/rating-rounds/r1/results?format=csv", headers=admin).text
    twos = client.get("/api/studies/two/rating-rounds/r1/results?format=csv", headers=admin).text
    assert served["test_ids"][0] in sims and "two-" not in sims and renamed[served["test_ids"][1]] in twos
    r = client.get("/api/rating-rounds/r1/results", headers=admin)
    assert (
        r.status_code == 409 and r.json()["detail"] == "the studies sim, two each have a rating round named 'r1': name the study"
    )

    assert main(["ratings", "results", "--name", "r1"]) == 2
    assert capsys.readouterr().err == (
        "tidysim: error: the studies sim, two each have a rating round named 'r1': give --study, "
        "e.g. `tidysim ratings results --name r1 --study sim`\n"
    )
    assert main(["ratings", "results", "--name", "r1", "--study", "two", "--format", "csv"]) == 0
    assert capsys.readouterr().out == twos
    assert main(["ratings", "results", "--name", "r1", "--study", "nosuch"]) == 2
    assert "no study named 'nosuch'" in capsys.readouterr().err
    assert main(["ratings", "results", "--name", "r2", "--study", "two"]) == 2
    assert "study 'two' has no rating round named 'r2'" in capsys.readouterr().err
