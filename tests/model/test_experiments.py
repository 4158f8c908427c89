"""A short seeded evaluation on a small simulated study produces all four tables (CI-sized); every
experiment runs on a researcher's own scenes with a population from an independent generator."""

from __future__ import annotations

import json

import pytest

from model.experiments.data import GroundTruth, StudyData
from model.experiments.diagnostics import peer_oracle
from model.experiments.run import split_study
from model.experiments.summary import summarise
from model.methods import Target, get_method
from server.cli import main
from sim_scenes.catalog import PAPER_SCENES
from sim_scenes.dataset import save
from sim_scenes.simulated import save_truth, simulate_dataset
from tests.kit import own_study


@pytest.fixture(scope="module")
def small_study(tmp_path_factory):
    folder = tmp_path_factory.mktemp("study")
    dataset, truth = simulate_dataset("ci", list(PAPER_SCENES), 14, seed=3)
    save(dataset, folder / "ci.json")
    save_truth(truth, folder / "ci.truth.json")
    return dataset, truth, folder


def test_held_out_objects_never_reach_training_data(small_study):
    dataset, _, _ = small_study
    study = split_study(dataset, n_test=3, seed=0)
    training = study.training(["office", "abstract_1"])
    placed = {o for u in training.users for a in u.arrangements.values() for o in a}
    assert "laptop" not in placed and "big_blue_box" not in placed
    assert "laptop" in study.test_users(["office"], with_held_out=True)[0].arrangements["office"]
    assert set(study.train_ids).isdisjoint(study.test_ids)


def test_ground_truth_ideal_is_closer_than_the_noisy_submission_to_itself(small_study):
    dataset, truth, _ = small_study
    study = StudyData(dataset, [], [p.id for p in dataset.participants])
    gt = GroundTruth(truth.study_truth(), dataset)
    user = study.users[dataset.participants[0].id]
    ideal = gt.ideal(user.user_id, study.scenes["dining"])
    own = user.arrangements["dining"]
    # submissions are the ideal plus a few cm of noise
    assert 0 < max(own[o].distance(ideal[o]) for o in own) < 0.3
    assert gt.label(user.user_id, study.scenes["dining"]) in ("handedness left", "handedness right")


@pytest.mark.slow
def test_short_seeded_evaluation_writes_all_four_tables(small_study):
    _, _, folder = small_study
    out = folder / "run"
    options = "--epochs 3 --test-users 3 --population 100 --seed 1".split()
    status = main(["evaluate", "--data", str(folder / "ci.json"), *options, "--out", str(out)])
    assert status == 0
    result = json.loads((out / "results.json").read_text())
    tables = {t["key"]: t for t in result["tables"]}
    assert list(tables) == ["known-scene", "new-object", "unseen-object", "new-scene"]
    assert tables["known-scene"]["columns"] == list(PAPER_SCENES)
    # every object of every scene, named with its scene; the paper's average over its four dining objects
    new_object = tables["new-object"]
    assert new_object["columns"] == [
        f"{s}: {o.id}" for s in PAPER_SCENES for o in small_study[0].scene(s).objects if not o.held_out
    ]
    assert new_object["average_columns"]["Average (paper's 4)"] == [
        "dining: cup",
        "dining: fork",
        "dining: knife",
        "dining: plate",
    ]
    assert tables["unseen-object"]["columns"] == ["abstract_1: big_blue_box", "office: laptop"]
    # each scene from the user's other scenes of its kind; the paper's average over the abstract pair
    assert tables["new-scene"]["columns"] == list(PAPER_SCENES)
    assert tables["new-scene"]["average_columns"]["Average (paper's scenes)"] == ["abstract_1", "abstract_2"]
    assert result["coverage"]["new-scene"]["ran"][2] == "dining from office"
    known = tables["known-scene"]["rows"]
    for method in ("Mean-Position", "NeatNet-No-Prefs", "Pose-Graph", "Positive-Example", "NeatNet"):
        cell = known[method]["Average"]
        assert cell["error_cm"]["n"] == 4 * 3  # 4 scenes x 3 test users
        assert 0 <= cell["proxy_rating"]["mean"] <= 10
    assert known["Positive-Example"]["dining"]["error_cm"]["mean"] == 0.0  # copies the user's own example
    assert known["Positive-Example"]["dining"]["ideal_error_cm"]["mean"] > 0.0  # ...which is noisy
    assert tables["unseen-object"]["rows"]["NeatNet"]["Average"]["error_cm"]["n"] == 2 * 3
    assert result["dataset_hash"] and result["command"].startswith("tidysim evaluate")
    # one NeatNet per (scene set, masking): 4 known-scene, 4 new-object (reused by unseen-object), 2 new-scene
    assert len(result["checkpoints"]) == 10
    assert set(result["checkpoint_sha256"]) == set(result["checkpoints"]) and all(result["checkpoint_sha256"].values())
    figures = result["figures"]
    assert all((out / f).exists() for f in figures) and any("user_space" in f for f in figures)
    # appendix-style figures for every experiment (the new-object one places the paper's cup)
    for stem in ("known_scene_dining", "new_object_cup", "unseen_object_laptop", "new_scene_abstract_2"):
        assert any(stem in f for f in figures), stem
    markdown = (out / "results.md").read_text()
    assert "Table 4" in markdown and "PROXY" in markdown
    # whole-scene tasks also say whether an arrangement is tidy for anybody (closest participant's ideal)
    pose_graph = known["Pose-Graph"]["dining"]
    assert pose_graph["nearest_ideal_error_cm"]["mean"] <= pose_graph["ideal_error_cm"]["mean"]
    assert "nearest_ideal_error_cm" not in tables["new-object"]["rows"]["Mean-Position"]["dining: cup"]
    # the multi-seed summary behind docs/results.md reads the run and puts the paper beside it
    summary = summarise([out / "results.json"], GroundTruth.load(folder / "ci.truth.json"))
    assert "5.72 " in summary and "2.58" in summary  # the paper's Table 2 (NeatNet cup, average)
    assert summary.count("NeatNet best in") == 4 and "Pose-Graph tidy but not personalised" in summary
    assert "dining: handedness right" in summary and "abstract_1: grouping " in summary  # errors split by label
    users = tables["known-scene"]["rows"]["NeatNet"]["dining"]["users"]
    assert users == sorted(result["split"]["test"])  # each value says whose it is


def test_peer_oracle_knowing_handedness_beats_the_population_mean(small_study):
    dataset, truth, _ = small_study
    study, gt = split_study(dataset, n_test=3, seed=0), GroundTruth(truth.study_truth(), dataset)
    scene = study.scenes["dining"]
    mean_position = get_method("Mean-Position")
    mean_position.fit(study.training(["dining"]))
    population = []
    for user in study.test_users(["dining"]):
        ideal = gt.ideal(user.user_id, scene)
        predicted = mean_position.predict(user, Target(scene, sorted(user.arrangements["dining"])))
        population.append(100 * sum(predicted[o].distance(ideal[o]) for o in predicted) / len(predicted))
    oracle = peer_oracle(study, gt, "dining")
    assert 0 < oracle < sum(population) / len(population)


# --- a researcher's own study: authored scenes, an independent generator ---------------------


@pytest.fixture(scope="module")
def own_run(tmp_path_factory):
    """`tidysim evaluate` on four authored scenes and 32 people from tests/kit/own_study.py (its own
    rules: per-person latent factors moving groups of objects). The kitchen's mug is held out in
    the scene file, the desk's pencil with --unseen."""
    folder = tmp_path_factory.mktemp("own")
    data = own_study.write_study(folder, n=32, seed=0)
    out = folder / "run"
    options = "--epochs 300 --test-users 8 --population 50 --seed 0 --unseen desk_corner:pencil".split()
    status = main(["evaluate", "--data", str(data), *options, "--out", str(out)])
    return status, json.loads((out / "results.json").read_text()), (out / "results.md").read_text()


def _ideal(table: dict, method: str, column: str) -> float:
    return table["rows"][method][column]["ideal_error_cm"]["mean"]


@pytest.mark.slow
def test_every_experiment_runs_on_authored_scenes_and_neatnet_beats_mean_position(own_run):
    status, result, markdown = own_run
    assert status == 0
    scenes = list(own_study.SCENES)
    tables = {t["key"]: t for t in result["tables"]}
    assert list(tables) == ["known-scene", "new-object", "unseen-object", "new-scene"]
    assert tables["known-scene"]["columns"] == scenes
    held_out = {"kitchen_counter: mug", "desk_corner: pencil"}
    every_object = [f"{s}: {o}" for s, (_, objects, _) in own_study.SCENES.items() for o, *_ in objects]
    assert tables["new-object"]["columns"] == [c for c in every_object if c not in held_out]
    assert tables["unseen-object"]["columns"] == ["kitchen_counter: mug", "desk_corner: pencil"]
    assert tables["new-scene"]["columns"] == scenes
    assert result["coverage"]["new-scene"]["ran"][0] == "kitchen_counter from vanity_shelf, bedside_table, desk_corner"
    assert all(not c["skipped"] for c in result["coverage"].values())
    assert result["unseen"] == {"desk_corner": ["pencil"]}
    # the generator's ideals, read from its own sidecar, give the error vs ideal
    for key, average in (("known-scene", "Average"), ("new-object", "Average (all)"), ("new-scene", "Average")):
        assert _ideal(tables[key], "NeatNet", average) < _ideal(tables[key], "Mean-Position", average), key
    # Mean-Position has no answer for an object it never saw; the paper's mean-style row there is Mean-With-Offset
    unseen = tables["unseen-object"]
    assert "Mean-Position" not in unseen["rows"]
    assert _ideal(unseen, "NeatNet", "Average") < _ideal(unseen, "Mean-With-Offset", "Average")
    assert "## What ran" in markdown and "unseen-object: ran on 2: kitchen_counter: mug, desk_corner: pencil" in markdown


def test_evaluate_names_an_unknown_scene_or_object(tmp_path, capsys):
    data = own_study.write_study(tmp_path, n=4, seed=0)
    for option, value, message in (
        ("--objects", "pantry", "no scene 'pantry'"),
        ("--unseen", "desk_corner:sofa", "scene 'desk_corner' has no object 'sofa'"),
        ("--unseen", "desk_corner", "expected SCENE:OBJECT"),
    ):
        assert main(["evaluate", "--data", str(data), option, value, "--no-neatnet", "--out", str(tmp_path / "x")]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_chosen_objects_and_skipped_experiments_are_reported(tmp_path, capsys):
    """--objects limits new-object; a study of one scene says why new-scene did not run."""
    data = own_study.write_study(tmp_path, n=12, seed=1)
    dataset = json.loads(data.read_text())
    dataset["study"]["scenes"] = ["vanity_shelf"]
    dataset["scenes"] = [s for s in dataset["scenes"] if s["id"] == "vanity_shelf"]
    for p in dataset["participants"]:
        p["arrangements"] = [a for a in p["arrangements"] if a["scene"] == "vanity_shelf"]
    data.write_text(json.dumps(dataset))
    out = tmp_path / "run"
    options = "--no-neatnet --test-users 3 --population 20".split()
    argv = ["evaluate", "--data", str(data), "--objects", "vanity_shelf:soap,vanity_shelf:comb", *options, "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "new-scene: did not run\n  skipped vanity_shelf: the study has no other scene to predict it from" in printed
    assert "unseen-object: did not run\n  skipped all scenes: no held-out objects" in printed
    result = json.loads((out / "results.json").read_text())
    new_object = next(t for t in result["tables"] if t["key"] == "new-object")
    assert new_object["columns"] == ["vanity_shelf: soap", "vanity_shelf: comb"]


@pytest.mark.slow
def test_plot_latent_colours_by_every_label_of_an_outside_sidecar(tmp_path, capsys):
    """train --plot-latent with the independent generator's sidecar: a panel and a linear probe per
    label; the probe reads the sign of the generator's first latent factor ("side") better than
    the majority class."""
    data = own_study.write_study(tmp_path, n=32, seed=0)
    out = tmp_path / "train"
    assert main(["train", "--data", str(data), "--epochs", "300", "--out", str(out), "--plot-latent", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "latent space, side: leave-one-out accuracy linear" in printed
    separation = json.loads((out / "summary.json").read_text())["latent"]["separation"]
    assert set(separation) == {"side", "depth"}
    assert separation["side"]["accuracy"] > separation["side"]["majority"] + 0.1
    assert (out / "latent.png").read_bytes()[:4] == b"\x89PNG"
