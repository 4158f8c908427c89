"""A short seeded evaluation on a small simulated study produces all four tables (CI-sized)."""

from __future__ import annotations

import json

import pytest

from model.experiments.data import GroundTruth, StudyData
from model.experiments.run import split_study
from model.experiments.summary import summarise
from server.cli import main
from sim_scenes.dataset import save
from sim_scenes.simulated import save_truth, simulate_dataset

PAPER_SCENES = ["abstract_1", "abstract_2", "dining", "office"]


@pytest.fixture(scope="module")
def small_study(tmp_path_factory):
    folder = tmp_path_factory.mktemp("study")
    dataset, truth = simulate_dataset("ci", PAPER_SCENES, 14, seed=3)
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
    gt = GroundTruth(truth)
    user = study.users[dataset.participants[0].id]
    ideal = gt.ideal(user.user_id, study.scenes["dining"])
    own = user.arrangements["dining"]
    # submissions are the ideal plus a few cm of noise
    assert 0 < max(own[o].distance(ideal[o]) for o in own) < 0.3
    assert gt.label(user.user_id, study.scenes["dining"]).endswith("-handed")


@pytest.mark.slow
def test_short_seeded_evaluation_writes_all_four_tables(small_study):
    _, _, folder = small_study
    out = folder / "run"
    status = main(["evaluate", "--data", str(folder / "ci.json"), "--epochs", "3", "--test-users", "3",
                   "--population", "100", "--seed", "1", "--out", str(out)])
    assert status == 0
    result = json.loads((out / "results.json").read_text())
    tables = {t["key"]: t for t in result["tables"]}
    assert list(tables) == ["known-scene", "new-object", "unseen-object", "new-scene"]
    assert tables["known-scene"]["columns"] == PAPER_SCENES
    assert {"cup", "fork", "knife", "plate"} <= set(tables["new-object"]["columns"])
    assert tables["unseen-object"]["columns"] == ["abstract_1: big_blue_box", "office: laptop"]
    assert tables["new-scene"]["columns"] == ["abstract_1", "abstract_2"]
    known = tables["known-scene"]["rows"]
    for method in ("Mean-Position", "NeatNet-No-Prefs", "Pose-Graph", "Positive-Example", "NeatNet"):
        cell = known[method]["Average"]
        assert cell["error_cm"]["n"] == 4 * 3  # 4 scenes x 3 test users
        assert 0 <= cell["proxy_rating"]["mean"] <= 10
    assert known["Positive-Example"]["dining"]["error_cm"]["mean"] == 0.0  # copies the user's own example
    assert known["Positive-Example"]["dining"]["ideal_error_cm"]["mean"] > 0.0  # ...which is noisy
    assert tables["unseen-object"]["rows"]["NeatNet"]["Average"]["error_cm"]["n"] == 2 * 3
    assert result["dataset_hash"] and result["command"].startswith("tidysim evaluate")
    assert len(result["checkpoints"]) == 8  # one NeatNet per (experiment, scene set)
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
    assert "nearest_ideal_error_cm" not in tables["new-object"]["rows"]["Mean-Position"]["cup"]
    # the multi-seed summary behind docs/results.md reads the run and puts the paper beside it
    summary = summarise([out / "results.json"], GroundTruth.load(folder / "ci.truth.json"))
    assert "5.72 " in summary and "2.58" in summary  # the paper's Table 2 (NeatNet cup, average)
    assert summary.count("NeatNet best in") == 4 and "Pose-Graph tidy but not personalised" in summary
    assert "dining: right-handed" in summary and "abstract_1: by " in summary  # errors split by preference
    users = tables["known-scene"]["rows"]["NeatNet"]["dining"]["users"]
    assert users == sorted(result["split"]["test"])  # each value says whose it is


def test_peer_oracle_knowing_handedness_beats_the_population_mean(small_study):
    from model.experiments.diagnostics import peer_oracle
    from model.methods import Target, get_method

    dataset, truth, _ = small_study
    study, gt = split_study(dataset, n_test=3, seed=0), GroundTruth(truth)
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
