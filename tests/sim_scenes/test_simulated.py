"""Simulated participants: determinism, plausibility, configured shares, preferences that
shape arrangements consistently, ideals for unseen scenes and objects, the truth sidecar."""

from __future__ import annotations

import gzip
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from server.cli import main
from server.config import get_settings
from server.db import upgrade
from sim_scenes.catalog import PAPER_SCENES
from sim_scenes.dataset import Placement, load
from sim_scenes.schema import Mesh, Scene, SceneObject, Surface
from sim_scenes.simulated import (
    Profile,
    ProfileConfig,
    abstract_groups,
    arrangement_error_cm,
    draft_steps,
    ideal_arrangement,
    load_truth,
    noisy_arrangement,
    proxy_rating,
    sample_profiles,
    save_truth,
    simulate_dataset,
)
from sim_scenes.truth import load_study_truth, parse_study_truth
from tests.sim_scenes.helpers import plausibility_problems

PAPER = list(PAPER_SCENES)


@pytest.fixture(scope="module")
def population() -> list[Profile]:
    return sample_profiles(75, seed=0)


def _by_id(placements) -> dict:
    return {p.object: p for p in placements}


def _with(profile: Profile, **changes) -> Profile:
    return replace(profile, **changes)


# --- determinism -----------------------------------------------------------------------------


def test_same_seed_same_study_other_seed_other_study() -> None:
    a, truth_a = simulate_dataset("s", PAPER, 6, seed=3)
    b, truth_b = simulate_dataset("s", PAPER, 6, seed=3)
    c, _ = simulate_dataset("s", PAPER, 6, seed=4)
    assert a.canonical_json() == b.canonical_json()
    assert truth_a.to_json() == truth_b.to_json()
    assert a.content_hash() != c.content_hash()


def test_a_participant_does_not_depend_on_how_many_are_simulated() -> None:
    small, _ = simulate_dataset("s", PAPER, 3, seed=0)
    large, _ = simulate_dataset("s", PAPER, 12, seed=0)
    assert small.participants == large.participants[:3]
    assert sample_profiles(3, 0) == sample_profiles(12, 0)[:3]


def test_dataset_marks_simulated_participants() -> None:
    dataset, truth = simulate_dataset("s", PAPER, 3, seed=0)
    assert [p.external_id for p in dataset.participants] == ["sim-0001", "sim-0002", "sim-0003"]
    assert all(p.simulated and p.state == "finished" for p in dataset.participants)
    assert all(
        a.state == "submitted" and all(pl.placed for pl in a.placements) for p in dataset.participants for a in p.arrangements
    )
    assert [s.id for s in dataset.scenes] == PAPER == dataset.study.scenes
    assert set(truth.ideals["sim-0001"]) >= set(PAPER) | {"bathroom_shelf"}, "ideals for every catalogue scene"


# --- physical plausibility -------------------------------------------------------------------


def test_every_arrangement_of_75_participants_is_physically_plausible(population, scenes) -> None:
    rng = np.random.default_rng(0)
    problems = []
    for i, profile in enumerate(population):
        for scene in scenes.values():
            for kind, placements in (
                ("ideal", ideal_arrangement(profile, scene)),
                ("noisy", noisy_arrangement(profile, scene, rng)),
            ):
                problems += [f"#{i} {scene.id} {kind}: {p}" for p in plausibility_problems(scene, placements)]
    assert problems == []


def test_cutlery_and_screens_keep_a_sensible_yaw(population, scenes) -> None:
    for profile in population:
        ideal = _by_id(ideal_arrangement(profile, scenes["dining"]))
        assert ideal["fork"].yaw == ideal["knife"].yaw == ideal["spoon"].yaw == 0.0
        noisy = _by_id(noisy_arrangement(profile, scenes["office"], np.random.default_rng(1)))
        assert abs(noisy["monitor"].yaw) < 0.35  # still facing the participant


# --- the configured distribution -------------------------------------------------------------


def test_factor_shares_match_the_configuration() -> None:
    config = ProfileConfig()
    profiles = sample_profiles(3000, seed=11, config=config)
    n = len(profiles)

    def close(share: float, p: float) -> bool:
        return abs(share - p) < 4 * math.sqrt(p * (1 - p) / n)

    assert close(sum(p.handedness == "left" for p in profiles) / n, config.p_left_handed)
    assert close(sum(p.grouping == "colour" for p in profiles) / n, config.p_group_by_colour)
    assert close(sum(p.line_axis == "x" for p in profiles) / n, config.p_lines_along_x)
    assert close(sum(p.size_order == "ascending" for p in profiles) / n, config.p_ascending)
    assert close(sum(p.spacing == "compact" for p in profiles) / n, config.p_compact)
    assert close(sum(p.sloppy for p in profiles) / n, config.p_sloppy)
    careful = [p.noise_sigma for p in profiles if not p.sloppy]
    assert config.noise_sigma[0] <= min(careful) and max(careful) <= config.noise_sigma[1]
    assert all(config.sloppy_sigma[0] <= p.noise_sigma <= config.sloppy_sigma[1] for p in profiles if p.sloppy)
    assert all(abs(p.offset[0]) <= config.offset_limit[0] and abs(p.offset[1]) <= config.offset_limit[1] for p in profiles)


def test_a_different_configuration_changes_the_shares() -> None:
    profiles = sample_profiles(400, seed=1, config=ProfileConfig(p_left_handed=0.5, p_sloppy=0.0))
    assert 0.4 < sum(p.handedness == "left" for p in profiles) / 400 < 0.6
    assert not any(p.sloppy for p in profiles)


def test_noise_has_the_profile_sigma(scenes) -> None:
    profile = _with(sample_profiles(1, 0)[0], noise_sigma=0.02, yaw_sigma=0.05, spacing="spacious", gap=0.06)
    scene = scenes["abstract_1"]
    ideal = _by_id(ideal_arrangement(profile, scene))
    rng = np.random.default_rng(5)
    deltas = [pl.x - ideal[pl.object].x for _ in range(200) for pl in noisy_arrangement(profile, scene, rng)]
    assert 0.015 < float(np.std(deltas)) < 0.025


# --- preferences shape arrangements ----------------------------------------------------------


def test_handedness_mirrors_the_handed_objects(population, scenes) -> None:
    right = _with(population[0], handedness="right", offset=(0.0, 0.0))
    left = _with(right, handedness="left")
    for scene_id, pairs in {
        "dining": [("fork", "plate", "knife"), ("napkin", "plate", "cup")],
        "office": [("lamp", "keyboard", "mouse"), ("laptop", "keyboard", "mug")],
    }.items():
        r, l_ = _by_id(ideal_arrangement(right, scenes[scene_id])), _by_id(ideal_arrangement(left, scenes[scene_id]))
        for left_of, centre, right_of in pairs:
            assert r[left_of].x < r[centre].x < r[right_of].x, (scene_id, left_of, right_of)
            assert l_[left_of].x > l_[centre].x > l_[right_of].x, (scene_id, left_of, right_of)
        for oid in r:
            assert l_[oid].x == pytest.approx(-r[oid].x, abs=1e-6), f"{scene_id}/{oid} mirrored"
    cups = _by_id(ideal_arrangement(right, scenes["dining"]))["cup"], _by_id(ideal_arrangement(left, scenes["dining"]))["cup"]
    assert cups[0].yaw == 0.0 and abs(cups[1].yaw) == pytest.approx(math.pi), "the handle faces the dominant hand"


def test_the_laptop_is_a_second_screen_beside_the_monitor(population, scenes) -> None:
    """The rule for the held-out laptop, by function and size: in the screen row, level with the
    monitor, on the side away from the mouse hand - not in the keyboard row."""
    for hand in ("right", "left"):
        ideal = _by_id(ideal_arrangement(_with(population[0], handedness=hand), scenes["office"]))
        laptop, monitor, keyboard = ideal["laptop"], ideal["monitor"], ideal["keyboard"]
        sign = 1 if hand == "right" else -1
        assert sign * (laptop.x - monitor.x) < -0.28, hand  # beyond the monitor's half width, non-dominant side
        assert sign * (ideal["mouse"].x - keyboard.x) > 0, hand
        assert laptop.y == pytest.approx(monitor.y, abs=0.03) and laptop.y > keyboard.y + 0.15, hand


def _lines(profile: Profile, scene: Scene) -> list[list]:
    ideal = _by_id(ideal_arrangement(profile, scene))
    across = "y" if profile.line_axis == "x" else "x"
    along = profile.line_axis
    return [
        [(getattr(ideal[o.id], along), getattr(ideal[o.id], across), o) for o in group]
        for group in abstract_groups(profile, scene)
    ]


@pytest.mark.parametrize("scene_id", ["abstract_1", "abstract_2"])
def test_abstract_lines_follow_grouping_direction_and_size_order(population, scenes, scene_id: str) -> None:
    scene = scenes[scene_id]
    for profile in population:
        groups = abstract_groups(profile, scene)
        attribute = profile.grouping
        assert len(groups) == 2 and all(len({getattr(o, attribute) for o in g}) == 1 for g in groups)
        lines = _lines(profile, scene)
        for line in lines:
            assert max(a for _, a, _ in line) - min(a for _, a, _ in line) < 1e-9, "a straight line"
            ordered = sorted(line, key=lambda t: t[0])
            volumes = [o.size[0] * o.size[1] * o.size[2] for _, _, o in ordered]
            assert volumes == sorted(volumes, reverse=profile.size_order == "descending")
        assert lines[0][0][1] < lines[1][0][1], "the first group takes the nearer / left line"


def test_group_flip_and_grouping_change_where_objects_go(population, scenes) -> None:
    scene = scenes["abstract_1"]
    base = _with(population[0], grouping="shape", group_flip=False, line_axis="x", offset=(0.0, 0.0))
    boxes_near = _by_id(ideal_arrangement(base, scene))
    boxes_far = _by_id(ideal_arrangement(_with(base, group_flip=True), scene))
    by_colour = _by_id(ideal_arrangement(_with(base, grouping="colour"), scene))
    assert boxes_near["box_red_s"].y < 0 < boxes_far["box_red_s"].y
    assert by_colour["box_red_s"].y == by_colour["cyl_red_m"].y != by_colour["box_blue_m"].y


def test_held_out_big_blue_box_extends_the_size_order(population, scenes) -> None:
    scene = scenes["abstract_1"]
    for profile in population[:20]:
        ideal = _by_id(ideal_arrangement(profile, scene))
        along = profile.line_axis
        line = [o for o in scene.objects if (o.shape == "box" if profile.grouping == "shape" else o.colour == "#2f5fd0")]
        positions = sorted(line, key=lambda o: getattr(ideal[o.id], along))
        end = positions[-1] if profile.size_order == "ascending" else positions[0]
        assert end.id == "big_blue_box"


def test_preferences_matter_more_than_noise(population, scenes) -> None:
    """Two people's ideals differ by far more than one person's noise, so a model that ignores
    who is tidying cannot score like one that learns it."""
    for scene_id in ("dining", "office", "abstract_1"):
        scene = scenes[scene_id]
        ideals = [ideal_arrangement(p, scene) for p in population[:30]]
        between = np.mean([arrangement_error_cm(ideals[i], ideals[j]) for i in range(30) for j in range(i + 1, 30)])
        within = np.mean(
            [
                arrangement_error_cm(noisy_arrangement(p, scene, np.random.default_rng(i)), ideals[i])
                for i, p in enumerate(population[:30])
            ]
        )
        assert between > 2 * within, scene_id


def _spread(arrangement: dict) -> float:
    """The arrangement's extent along x plus its extent along y."""
    return np.ptp([p.x for p in arrangement.values()]) + np.ptp([p.y for p in arrangement.values()])


def test_spacing_and_offset_shift_consistently_across_scenes(population, scenes) -> None:
    base = _with(population[0], handedness="right", offset=(0.0, 0.0), gap=0.02, spacing="compact")
    wide = _with(base, gap=0.06, spacing="spacious")
    shifted = _with(base, offset=(0.06, 0.0))
    for scene_id in ("dining", "abstract_2"):
        a, b = _by_id(ideal_arrangement(base, scenes[scene_id])), _by_id(ideal_arrangement(wide, scenes[scene_id]))
        assert _spread(b) > _spread(a) + 0.05, scene_id
        c = _by_id(ideal_arrangement(shifted, scenes[scene_id]))
        assert np.mean([c[o].x - a[o].x for o in a]) == pytest.approx(0.06, abs=0.01)


# --- unseen scenes and objects ---------------------------------------------------------------


def _obj(oid: str, name: str, builder: str, size, shape: str = "other", colour: str = "#888888") -> SceneObject:
    return SceneObject(id=oid, name=name, label=name, mesh=Mesh(builder=builder), size=size, shape=shape, colour=colour)


def test_ideal_for_a_scene_never_seen_before(population) -> None:
    scene = Scene(
        id="picnic",
        title="Picnic",
        kind="real",
        instructions="tidy",
        surface=Surface(width=0.9, depth=0.6),
        objects=[
            _obj("plate", "paper plate", "plate", (0.22, 0.22, 0.02), "cylinder"),
            _obj("fork", "plastic fork", "fork", (0.02, 0.16, 0.01)),
            _obj("teapot", "teapot", "box", (0.2, 0.14, 0.15)),
            _obj("apple", "apple", "sphere", (0.08, 0.08, 0.08), "sphere"),
            _obj("vase", "vase", "cylinder", (0.1, 0.1, 0.25), "cylinder"),
            _obj("mug2", "tea mug", "mug", (0.12, 0.085, 0.095)),
        ],
    )
    for profile in population:
        ideal = ideal_arrangement(profile, scene)
        assert plausibility_problems(scene, ideal) == []
        got = _by_id(ideal)
        assert (got["fork"].x - got["plate"].x) * profile.hand_sign < 0, "fork on the non-dominant side, no knife needed"


def test_ideal_for_abstract_scene_with_unseen_shapes(population) -> None:
    red, green = "#ff0000", "#00ff00"
    kinds = [("torus", red), ("capsule", green), ("torus", green), ("capsule", red), ("torus", red), ("capsule", green)]
    objects = [
        _obj(f"o{i}", f"thing {i}", shape, (0.04 + 0.01 * i,) * 3, shape, colour) for i, (shape, colour) in enumerate(kinds)
    ]
    scene = Scene(
        id="abstract_x",
        title="x",
        kind="abstract",
        instructions="two lines",
        surface=Surface(width=0.8, depth=0.8),
        objects=objects,
    )
    for profile in population[:20]:
        assert plausibility_problems(scene, ideal_arrangement(profile, scene)) == []
        assert len(abstract_groups(profile, scene)) == 2


def test_a_crowded_abstract_line_closes_its_gaps_to_fit(population) -> None:
    objects = [_obj(f"b{i}", f"box {i}", "box", (0.1, 0.1, 0.1), "box", "#0000ff") for i in range(8)]
    scene = Scene(
        id="crowded", title="x", kind="abstract", instructions="x", surface=Surface(width=0.9, depth=0.9), objects=objects
    )
    for profile in population[:10]:
        assert plausibility_problems(scene, ideal_arrangement(profile, scene)) == []


# --- drafts, errors, ratings, truth ----------------------------------------------------------


def test_drafts_grow_towards_the_final_arrangement(population, scenes) -> None:
    final = ideal_arrangement(population[0], scenes["office"])
    drafts = draft_steps(final)
    placed = [sum(p.placed for p in d) for d in drafts]
    assert placed == sorted(placed) and 0 < placed[0] and placed[-1] < len(final)


def test_arrangement_error_and_proxy_rating() -> None:
    truth = [Placement(object="a", x=0.0, y=0.0), Placement(object="b", x=1.0, y=0.0)]
    pred = [Placement(object="a", x=0.03, y=0.04), Placement(object="b", x=1.0, y=0.0)]
    assert arrangement_error_cm(pred, truth) == pytest.approx(2.5)
    assert arrangement_error_cm(pred, truth, objects=["a"]) == pytest.approx(5.0)
    with pytest.raises(ValueError, match="'b' is not placed"):
        arrangement_error_cm([pred[0], Placement(object="b", placed=False)], truth)
    assert proxy_rating(0.0) == 10.0
    assert proxy_rating(10.0) == pytest.approx(10 * math.exp(-1))
    ratings = [proxy_rating(e) for e in (0, 1, 2, 5, 10, 50, 1000)]
    assert ratings == sorted(ratings, reverse=True) and all(0 <= r <= 10 for r in ratings)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            proxy_rating(bad)


def test_truth_round_trips_through_json(tmp_path: Path) -> None:
    dataset, truth = simulate_dataset("s", ["dining", "abstract_1"], 4, seed=9)
    path = tmp_path / "truth" / "s.json"
    save_truth(truth, path)
    loaded = load_truth(path)
    assert loaded.to_json() == truth.to_json()
    assert loaded.profiles["sim-0002"] == truth.profiles["sim-0002"]
    assert loaded.ideal("sim-0001", "office") == truth.ideal("sim-0001", "office")
    assert "sim-0001" in path.read_text() and "handedness" in path.read_text()
    assert "handedness" not in dataset.canonical_json(), "profiles never leak into the dataset"


# --- the generic sidecar ---------------------------------------------------------------------


def test_sidecar_carries_labels_and_ideals_for_any_generator(tmp_path: Path) -> None:
    """The simulator writes the generic format (labels, ideals, the scenes' key labels); an outside
    file keyed by external id is found for a dataset whose ids a server changed; version 1 files
    are still read."""

    dataset, truth = simulate_dataset("s", ["dining", "abstract_1"], 3, seed=2)
    save_truth(truth, tmp_path / "s.json")
    sidecar = load_study_truth(tmp_path / "s.json")
    person = sidecar.find("sim-0002")
    assert person.labels["handedness"] == truth.profiles["sim-0002"].handedness
    assert person.ideal["dining"] == truth.ideal("sim-0002", "dining")
    assert sidecar.scene_labels["abstract_1"] == ["grouping", "line_axis"] and sidecar.scene_labels["dining"] == ["handedness"]
    assert sidecar.problems(dataset) == []
    outside = {
        "format": "tidysim-truth",
        "version": 2,
        "study": "x",
        "participants": [
            {"external_id": "ext-1", "labels": {"habit": "tidy"}, "ideal": {"dining": [{"object": "plate", "x": 0.1, "y": 0.2}]}}
        ],
    }
    found = parse_study_truth(outside).find("p_server_given", external_id="ext-1")
    assert found.labels == {"habit": "tidy"} and found.ideal["dining"][0].x == 0.1
    v1 = json.loads(gzip.decompress((Path(__file__).parents[2] / "results/sim75/data/sim75.truth.json.gz").read_bytes()))
    old = parse_study_truth(v1)
    assert len(old.participants) == 75 and old.scene_labels["office"] == ["handedness"]
    assert old.find(v1["participants"]["sim-0001"]["participant_id"]).labels["grouping"] in ("colour", "shape")


@pytest.mark.parametrize(
    "change, message",
    [
        ({"format": "other"}, "not a tidysim-truth file"),
        ({"participants": [{"labels": {}}]}, "participant_id or external_id"),
        ({"participants": [{"participant_id": "a", "labels": {"size": 1.5}}]}, "participants.0.labels.size"),
        ({"scene_labels": {"dining": ["mood"]}}, "no participant has the labels ['mood']"),
    ],
)
def test_a_broken_sidecar_is_refused_naming_the_problem(change, message) -> None:
    data = {"format": "tidysim-truth", "version": 2, "study": "x", "participants": [{"participant_id": "a"}], **change}
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse_study_truth(data, "lab.truth.json")


# --- generic rules on a researcher's own scenes ----------------------------------------------


def _own_shelf() -> Scene:
    def obj(oid: str, name: str, size: tuple[float, float, float]) -> SceneObject:
        return SceneObject(id=oid, name=name, label=name, mesh=Mesh(builder="box"), size=size)

    return Scene(
        id="lab_shelf",
        title="Lab shelf",
        kind="real",
        instructions="Tidy up.",
        surface=Surface(width=1.2, depth=0.45),
        objects=[
            obj("shampoo", "shampoo bottle", (0.07, 0.07, 0.21)),
            obj("soap", "bar of soap", (0.09, 0.06, 0.03)),
            obj("red_mug", "red mug", (0.09, 0.08, 0.1)),
            obj("water", "water bottle", (0.07, 0.07, 0.24)),
            obj("brush", "toothbrush", (0.02, 0.19, 0.025)),
            obj("blue_mug", "blue mug", (0.09, 0.08, 0.1)),
        ],
    )


def _depth(obj: SceneObject, yaw: float) -> float:
    return abs(math.sin(yaw)) * obj.size[0] + abs(math.cos(yaw)) * obj.size[1]


def test_generic_rules_use_names_sizes_and_the_surface(population) -> None:
    """No short thing stands behind a tall one; things of one kind (same last name word) sit side by
    side; handles point to the dominant side; long things lie along the row."""
    scene = _own_shelf()
    for profile in population[:30]:
        ideal = _by_id(ideal_arrangement(profile, scene))
        back_line = {o: ideal[o].y + _depth(scene.object(o), ideal[o].yaw) / 2 for o in ideal}  # its row's back
        assert (
            max(back_line[o] for o in ("soap", "red_mug", "blue_mug", "brush"))
            <= min(back_line[o] for o in ("shampoo", "water")) + 0.005
        )
        mugs = sorted((ideal["red_mug"].x, ideal["blue_mug"].x))
        same_row = [o for o in ("soap", "brush") if abs(ideal[o].y - ideal["red_mug"].y) < 0.05]
        assert not any(mugs[0] < ideal[o].x < mugs[1] for o in same_row), "the mugs stay together"
        assert ideal["red_mug"].yaw == pytest.approx(0.0 if profile.handedness == "right" else math.pi)
        assert ideal["brush"].yaw == pytest.approx(math.pi / 2)
        assert plausibility_problems(scene, list(ideal.values())) == []


def test_simulate_arranges_scene_files_from_a_folder(tmp_path: Path, monkeypatch) -> None:
    """`tidysim simulate --scenes` on a researcher's own scene files (TIDYSIM_SCENE_DIRS): the
    export has them and the sidecar has every participant's ideal of them."""

    folder = tmp_path / "lab"
    folder.mkdir()
    scene = _own_shelf()
    (folder / "lab_shelf.yaml").write_text(yaml.safe_dump(scene.model_dump(mode="json")))
    monkeypatch.setenv("TIDYSIM_SCENE_DIRS", str(folder))
    get_settings.cache_clear()
    url = f"sqlite:///{tmp_path / 'sim.db'}"
    upgrade(url)
    out = tmp_path / "lab.json"
    try:
        simulate = ["--database-url", url, "simulate", "--study", "lab", "--scenes", "lab_shelf,dining"]
        assert main([*simulate, "--participants", "3", "--seed", "1", "--export", str(out)]) == 0
    finally:
        get_settings.cache_clear()
    dataset, sidecar = load(out), load_study_truth(tmp_path / "lab.truth.json")
    assert dataset.study.scenes == ["lab_shelf", "dining"] and dataset.scene("lab_shelf").objects == scene.objects
    assert sidecar.problems(dataset) == [] and sidecar.scene_labels["lab_shelf"] == ["handedness", "size_order"]
    for participant in dataset.participants:
        person = sidecar.find(participant.id)
        profile = Profile.from_json(person.profile)
        assert person.ideal["lab_shelf"] == ideal_arrangement(profile, scene)
        submitted = next(a for a in participant.arrangements if a.scene == "lab_shelf")
        assert 0 < arrangement_error_cm(submitted.placements, person.ideal["lab_shelf"]) < 20
