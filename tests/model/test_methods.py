"""Each baseline on a tiny hand-made case with a known answer, plus the registry and save/load."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from model.experiments.data import StudyData, examples_of
from model.methods import (
    NotApplicable,
    Pose,
    Target,
    TrainingData,
    UserExamples,
    available_methods,
    get_method,
    load_method,
    save_method,
    target_from_names,
)
from model.methods.neatnet_methods import _same_training, decoder_objects
from sim_scenes.catalog import get_scene
from sim_scenes.schema import Mesh, Scene, SceneObject, Surface


def make_scene(scene_id: str, names: list[str], kind: str = "real", **per_object) -> Scene:
    objects = [
        SceneObject(
            id=n.replace(" ", "_"), name=n, label=n, mesh=Mesh(builder="box"), size=(0.1, 0.1, 0.1), **per_object.get(n, {})
        )
        for n in names
    ]
    return Scene(id=scene_id, title=scene_id, kind=kind, instructions="", surface=Surface(width=1.0, depth=0.6), objects=objects)


# Hand-made 3-d "word vectors": condiments close together, cutlery close together.
FAKE_VECTORS = {
    "salt": [1.0, 0.1, 0.0],
    "pepper": [1.0, 0.0, 0.0],
    "plate": [0.0, 0.0, 1.0],
    "fork": [0.0, 1.0, 0.0],
    "knife": [0.1, 1.0, 0.0],
    "spoon": [0.0, 1.0, 0.1],
}


def fake_word_vectors(names: list[str]) -> np.ndarray:
    return np.array([FAKE_VECTORS[n] for n in names])


TABLE = make_scene("table", ["salt", "pepper", "plate", "fork", "knife", "spoon"])


def user(user_id: str, scene_id: str, **poses: tuple[float, float]) -> UserExamples:
    return UserExamples(user_id, {scene_id: {o: Pose(*xy) for o, xy in poses.items()}})


def training(users: list[UserExamples], *scenes: Scene) -> TrainingData:
    return TrainingData({s.id: s for s in scenes or (TABLE,)}, users)


def test_registry_has_every_paper_method():
    expected = {
        "Positive-Example",
        "Random-Position",
        "Mean-Position",
        "NeatNet",
        "NeatNet-No-Prefs",
        "Pose-Graph",
        "Mean-With-Offset",
        "Nearest-Neighbour",
        "Weighted-kNN-Regression",
        "Random-User",
        "kNN-Scene-Projection",
    }
    assert expected <= set(available_methods())
    assert get_method("Mean-Position").name == "Mean-Position"
    with pytest.raises(KeyError, match="available"):
        get_method("No-Such-Method")


def test_positive_example_copies_the_users_example_and_refuses_unknown_objects():
    examples = user("u", "table", plate=(0.1, 0.2), fork=(-0.1, 0.2))
    method = get_method("Positive-Example")
    assert method.predict(examples, Target(TABLE, ["plate"])) == {"plate": Pose(0.1, 0.2)}
    with pytest.raises(NotApplicable):
        method.predict(examples, Target(TABLE, ["knife"]))


def test_mean_position_is_the_training_mean():
    method = get_method("Mean-Position")
    method.fit(training([user("a", "table", plate=(0.0, 0.1)), user("b", "table", plate=(0.2, 0.3))]))
    pose = method.predict(UserExamples("t"), Target(TABLE, ["plate"]))["plate"]
    assert (pose.x, pose.y) == pytest.approx((0.1, 0.2))
    with pytest.raises(NotApplicable):
        method.predict(UserExamples("t"), Target(TABLE, ["salt"]))


def test_random_position_stays_on_the_surface_and_is_reproducible():
    method = get_method("Random-Position", seed=3)
    target = Target(TABLE, TABLE.object_ids)
    first = method.predict(UserExamples("t"), target)
    assert first == method.predict(UserExamples("t"), target)
    assert first != get_method("Random-Position", seed=4).predict(UserExamples("t"), target)
    assert all(TABLE.surface.contains(p.x, p.y) for p in first.values())


def test_mean_with_offset_is_near_the_centre_of_the_users_other_objects():
    examples = user("u", "table", plate=(0.0, 0.0), fork=(0.2, 0.0), knife=(0.1, 0.3))
    pose = get_method("Mean-With-Offset").predict(examples, Target(TABLE, ["salt"]))["salt"]
    radius = TABLE.object("salt").footprint_radius
    assert math.hypot(pose.x - 0.1, pose.y - 0.1) == pytest.approx(radius)


def test_nearest_neighbour_puts_salt_next_to_pepper():
    examples = user("u", "table", pepper=(0.3, 0.2), plate=(0.0, 0.0), fork=(-0.2, 0.0))
    pose = get_method("Nearest-Neighbour", word_vectors=fake_word_vectors).predict(examples, Target(TABLE, ["salt"]))["salt"]
    # beside the pepper, footprints touching, on the side towards the centre of the table
    assert (pose.x, pose.y) == pytest.approx((0.3 - 0.1, 0.2))


def test_nearest_neighbour_with_real_glove_vectors_puts_salt_next_to_pepper():
    scene = make_scene("desk", ["salt", "pepper", "laptop", "book"])
    examples = user("u", "desk", pepper=(-0.3, 0.1), laptop=(0.0, 0.0), book=(0.3, 0.1))
    pose = get_method("Nearest-Neighbour").predict(examples, Target(scene, ["salt"]))["salt"]
    assert pose.distance(Pose(-0.3, 0.1)) == pytest.approx(0.1)


def test_weighted_knn_regression_averages_the_three_most_similar_objects():
    examples = user("u", "table", fork=(0.0, 0.0), knife=(0.3, 0.0), spoon=(0.0, 0.3), plate=(5.0, 5.0), pepper=(-5.0, 5.0))
    # the new object is the fork: its 3 nearest are fork-like (knife and spoon equally far), plate/pepper ignored
    method = get_method("Weighted-kNN-Regression", word_vectors=fake_word_vectors)
    pose = method.predict(examples.without("table", ["fork"]), Target(TABLE, ["fork"]))["fork"]
    assert pose.y < 1.0 and pose.x < 1.0  # far objects did not contribute much
    equal = user("u", "table", knife=(0.3, 0.0), spoon=(0.0, 0.3), salt=(9.0, 9.0))
    knn = get_method("Weighted-kNN-Regression", k=2, word_vectors=fake_word_vectors)
    pose = knn.predict(equal, Target(TABLE, ["fork"]))["fork"]
    assert (pose.x, pose.y) == pytest.approx((0.15, 0.15))  # knife and spoon at the same word distance


def test_random_user_copies_one_training_users_arrangement():
    users = [user("a", "table", plate=(0.0, 0.1), fork=(0.2, 0.1)), user("b", "table", plate=(0.5, 0.1), fork=(0.3, 0.1))]
    method = get_method("Random-User", seed=1)
    method.fit(training(users))
    got = method.predict(UserExamples("t"), Target(TABLE, ["plate", "fork"]))
    assert got in [{o: p for o, p in u.arrangements["table"].items()} for u in users]
    with pytest.raises(NotApplicable):
        method.predict(UserExamples("t"), Target(TABLE, ["salt"]))


def test_knn_scene_projection_copies_the_user_s_grouping_from_the_other_scene(tmp_path):
    colours = {"red cube": {"colour": "#ff0000", "shape": "box"}, "blue cube": {"colour": "#0000ff", "shape": "box"}}
    scene_a = make_scene("abstract_a", ["red cube", "blue cube"], kind="abstract", **colours)
    colours_b = {"red ball": {"colour": "#ff0000", "shape": "sphere"}, "blue ball": {"colour": "#0000ff", "shape": "sphere"}}
    scene_b = make_scene("abstract_b", ["red ball", "blue ball"], kind="abstract", **colours_b)
    method = get_method("kNN-Scene-Projection", k=1)
    method.fit(TrainingData({s.id: s for s in (scene_a, scene_b)}, []))
    examples = user("u", "abstract_a", red_cube=(-0.3, 0.0), blue_cube=(0.3, 0.0))
    got = method.predict(examples, Target(scene_b, ["red_ball", "blue_ball"]))
    assert (got["red_ball"].x, got["blue_ball"].x) == pytest.approx((-0.3, 0.3))
    save_method(method, tmp_path / "knn.pt")
    assert load_method(tmp_path / "knn.pt").predict(examples, Target(scene_b, ["red_ball", "blue_ball"])) == got


def test_a_target_is_all_of_its_scene_or_the_objects_named_there():
    assert Target(TABLE).object_ids == TABLE.object_ids  # None: every object, in the scene's order
    assert Target(TABLE, []).object_ids == []
    seen = {"salt": Pose(0.1, 0.2)}
    target = Target(TABLE, ["fork", "salt"], seen)
    assert (target.object_ids, target.observed) == (["fork", "salt"], seen)
    assert Target(TABLE, ["fork"]).observed == {}
    assert dataclasses.replace(target, observed={}) == Target(TABLE, ["fork", "salt"])
    with pytest.raises(ValueError, match="has no objects \\['cup'\\]"):
        Target(TABLE, ["fork", "cup"])


def test_target_from_names_builds_a_scene():
    target = target_from_names(["coffee mug", "laptop"])
    assert target.object_ids == ["coffee_mug", "laptop"]
    assert target.scene.object("coffee_mug").name == "coffee mug"


@pytest.mark.parametrize("name", ["Mean-Position", "Random-User", "Pose-Graph"])
def test_fitted_methods_round_trip_through_weights_only_save(tmp_path, name):
    users = [user(f"u{i}", "table", plate=(0.01 * i, 0.1), fork=(0.2 + 0.01 * i, 0.1 + 0.002 * (i % 3))) for i in range(12)]
    method = get_method(name)
    method.fit(training(users))
    save_method(method, tmp_path / "m.pt")
    loaded = load_method(tmp_path / "m.pt")
    examples = user("t", "table", plate=(0.0, 0.1), fork=(0.2, 0.1))
    target = Target(TABLE, ["plate", "fork"])
    assert loaded.predict(examples, target) == method.predict(examples, target)


def test_weighted_knn_regression_is_the_inverse_word_distance_mean_of_the_k_nearest():
    # unit vectors at distances 1, 1, sqrt(2) and 2 from the query: the farthest is not among k = 3
    r = np.sqrt(0.75)
    vectors = {
        "query": [1, 0, 0, 0],
        "near a": [0.5, r, 0, 0],
        "near b": [0.5, 0, r, 0],
        "side": [0, 0, 0, 1],
        "opposite": [-1, 0, 0, 0],
    }
    scene = make_scene("s", list(vectors))
    examples = user("u", "s", near_a=(0.0, 0.0), near_b=(1.0, 0.0), side=(0.0, 1.0), opposite=(9.0, 9.0))
    method = get_method("Weighted-kNN-Regression", word_vectors=lambda names: np.array([vectors[n] for n in names]))
    pose = method.predict(examples, Target(scene, ["query"]))["query"]
    weights = np.array([1.0, 1.0, 1 / np.sqrt(2)])  # 1 / word distance
    expected = weights @ np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]) / weights.sum()
    assert (pose.x, pose.y) == pytest.approx(tuple(expected), abs=1e-5)


@pytest.mark.parametrize("name", ["Mean-With-Offset", "Nearest-Neighbour", "Weighted-kNN-Regression"])
def test_methods_that_place_relative_to_the_users_objects_need_some(name):
    method = get_method(name, word_vectors=fake_word_vectors) if name != "Mean-With-Offset" else get_method(name)
    with pytest.raises(NotApplicable):
        method.predict(user("u", "table", salt=(0.0, 0.0)), Target(TABLE, ["salt"]))


def test_knn_scene_projection_needs_an_example_scene_of_the_same_kind():
    method = get_method("kNN-Scene-Projection", word_vectors=fake_word_vectors)
    method.fit(training([]))
    with pytest.raises(NotApplicable):  # only the target scene itself: nothing to project from
        method.predict(user("u", "table", salt=(0.0, 0.0)), Target(TABLE, ["pepper"]))


def test_neatnet_decoder_graph_leaves_out_held_out_objects_unless_asked_for():
    office = get_scene("office")
    assert "laptop" not in decoder_objects(Target(office, ["mouse"]))
    assert set(decoder_objects(Target(office, ["mouse"]))) == set(office.object_ids) - {"laptop"}
    assert "laptop" in decoder_objects(Target(office, ["laptop"]))


def xy(poses: dict[str, Pose]) -> list[float]:
    return [v for o in sorted(poses) for v in (poses[o].x, poses[o].y)]


@pytest.fixture(scope="module")
def tiny_neatnet(toy_dataset):
    """NeatNet fitted for a few epochs on the toy dining users (enough to exercise the wrapper)."""

    ids = [p.id for p in toy_dataset.participants]
    study = StudyData(toy_dataset, ids[:16], ids[16:])
    method = get_method("NeatNet", overrides={"epochs": 3})
    method.fit(study.training(["dining"]))
    return method, study


def test_neatnet_no_prefs_gives_every_user_the_same_arrangement(tiny_neatnet):
    neatnet, study = tiny_neatnet
    no_prefs = get_method("NeatNet-No-Prefs")
    no_prefs.share_from(neatnet)
    scene = study.scenes["dining"]
    right, left = (study.users[u].only(["dining"]) for u in study.test_ids[:2])  # p016 right-, p017 left-handed
    target = Target(scene, ["fork", "cup"])
    assert no_prefs.predict(right, target) == no_prefs.predict(left, target)
    # NeatNet itself encodes the examples (one forward pass for several users = one at a time)
    batched = neatnet.predict_many([(right, target), (left, target)])
    for together, alone in zip(batched, [neatnet.predict(right, target), neatnet.predict(left, target)]):
        assert xy(together) == pytest.approx(xy(alone), abs=1e-6)
    assert xy(batched[0]) != pytest.approx(xy(batched[1]), abs=1e-6)
    with pytest.raises(NotApplicable):
        neatnet.predict(UserExamples("nobody"), target)


def test_neatnet_no_prefs_needs_no_examples(tiny_neatnet):
    neatnet, study = tiny_neatnet
    no_prefs = get_method("NeatNet-No-Prefs")
    no_prefs.share_from(neatnet)
    target = Target(study.scenes["dining"], ["fork"])
    assert no_prefs.predict(UserExamples("x"), target) == no_prefs.predict(study.users[study.test_ids[0]], target)


def test_neatnet_reuses_its_finished_checkpoint_and_retries_a_diverged_training(toy_dataset, tmp_path):
    ids = [p.id for p in toy_dataset.participants]
    train = StudyData(toy_dataset, ids[:16], ids[16:]).training(["dining"])
    first = get_method("NeatNet", overrides={"epochs": 2}, out_dir=str(tmp_path / "run"))
    first.fit(train)
    again = get_method("NeatNet", overrides={"epochs": 2}, out_dir=str(tmp_path / "run"))
    again.fit(train)  # picks up the finished checkpoint instead of training anew: no epoch is added
    assert len((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()) == 2
    assert again.history == first.history
    target = Target(train.scenes["dining"], ["cup"])
    examples = user_examples_of(toy_dataset, ids[16])
    assert again.predict(examples, target) == first.predict(examples, target)
    # another config, other users or another seed is another training: the checkpoint is not used
    scenes, users = list(train.scenes), [u.user_id for u in train.users]
    config = first.build_config("real")
    assert _same_training(str(tmp_path / "run"), config, scenes, users, 0) is not None
    assert _same_training(str(tmp_path / "run"), config.replace(epochs=3), scenes, users, 0) is None
    assert _same_training(str(tmp_path / "run"), config, scenes, users[1:], 0) is None
    assert _same_training(str(tmp_path / "run"), config, scenes, users, 1) is None
    exploding = get_method("NeatNet", overrides={"epochs": 5, "lr": 1e9}, out_dir=str(tmp_path / "boom"))
    with pytest.raises(FloatingPointError):
        exploding.fit(train)
    assert [r["lr"] for r in exploding.retries] == [1e9, 5e8]  # halved after each divergence


def user_examples_of(dataset, participant_id: str) -> UserExamples:
    participant = next(p for p in dataset.participants if p.id == participant_id)
    return examples_of(participant, {s.id: s for s in dataset.scenes})


def test_k_is_an_option_of_the_knn_methods_only():
    """`with_options(k=...)` (a /predict request's k) answers as a method fitted with that k would,
    without changing the fitted one; methods without k refuse it by name."""
    examples = user("u", "table", knife=(0.3, 0.0), spoon=(0.0, 0.3), salt=(9.0, 9.0))
    fitted = get_method("Weighted-kNN-Regression", word_vectors=fake_word_vectors)
    one = fitted.with_options(k=1).predict(examples, Target(TABLE, ["fork"]))["fork"]
    assert (one.x, one.y) == pytest.approx((0.3, 0.0), abs=1e-4)  # the knife is the fork's nearest word
    assert fitted.k == 3 and fitted.with_options(k=2).k == 2
    with pytest.raises(ValueError, match="Mean-Position has no option k"):
        get_method("Mean-Position").with_options(k=1)
    with pytest.raises(ValueError, match="at least 1"):
        get_method("kNN-Scene-Projection", k=0)


def test_inline_example_scene_is_projected_onto_the_target():
    """A scene that is in no catalogue (a robot's observed table) serves as an example once its
    definition travels with the examples."""
    seen = make_scene("request-example-1", ["fork", "salt"])
    examples = UserExamples("robot", {seen.id: {"fork": Pose(-0.3, 0.1), "salt": Pose(0.25, -0.2)}}, {seen.id: seen})
    method = get_method("kNN-Scene-Projection", k=1, word_vectors=fake_word_vectors)
    method.fit(training([]))
    got = method.predict(examples, Target(TABLE, ["knife", "pepper"]))
    assert (got["knife"].x, got["knife"].y) == pytest.approx((-0.3, 0.1), abs=1e-4)
    assert (got["pepper"].x, got["pepper"].y) == pytest.approx((0.25, -0.2), abs=1e-4)
    with pytest.raises(NotApplicable):  # without the definition the example cannot be read
        method.predict(UserExamples("robot", examples.arrangements), Target(TABLE, ["knife"]))


@pytest.mark.parametrize("name", ["Nearest-Neighbour", "Weighted-kNN-Regression", "Mean-With-Offset"])
def test_partly_observed_scene_is_completed(name):
    """Objects observed in the target scene are the user's arrangement of it; the rest is predicted
    relative to them (what /predict does with a robot's partly tidy table)."""
    scene = target_from_names(["salt", "pepper", "fork", "plate"], scene_id="request-target").scene
    observed = {"pepper": Pose(0.3, 0.2), "plate": Pose(0.0, 0.0)}
    kwargs = {"word_vectors": fake_word_vectors} if name != "Mean-With-Offset" else {}
    got = get_method(name, **kwargs).predict(UserExamples("robot", {scene.id: observed}), Target(scene, ["salt", "fork"]))
    assert set(got) == {"salt", "fork"}
    if name == "Mean-With-Offset":
        assert math.hypot(got["salt"].x - 0.15, got["salt"].y - 0.1) == pytest.approx(scene.object("salt").footprint_radius)
    else:  # salt goes by the pepper, its nearest word
        assert got["salt"].distance(Pose(0.3, 0.2)) <= 0.1 + 1e-9
