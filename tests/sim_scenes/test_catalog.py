"""The bundled scene files (validity, the paper's scenes, error messages) and scene folders."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from sim_scenes.catalog import (
    PAPER_SCENES,
    SCENES_DIR,
    SceneFileError,
    catalog,
    get_scene,
    load_catalogue,
    load_scene,
    scene_files,
    validate_files,
)
from sim_scenes.schema import semantic_features

BUNDLED = scene_files()


def test_catalogue_holds_the_paper_scenes_and_one_of_our_own(scenes) -> None:
    assert set(PAPER_SCENES) <= set(scenes)
    assert len(set(scenes) - set(PAPER_SCENES)) >= 1
    assert get_scene("dining") is scenes["dining"]
    with pytest.raises(KeyError, match="unknown scene 'nope'"):
        get_scene("nope")


@pytest.mark.parametrize("path", BUNDLED, ids=[p.stem for p in BUNDLED])
def test_every_bundled_file_validates_including_mesh_builders(path: Path) -> None:
    scene = load_scene(path)
    assert scene.id == path.stem
    assert validate_files([path]) == []


def test_held_out_objects_for_the_unseen_object_experiment(scenes) -> None:
    office_held = [o for o in scenes["office"].objects if o.held_out]
    assert [o.name for o in office_held] == ["laptop"]
    abstract = scenes["abstract_1"]
    (big,) = [o for o in abstract.objects if o.held_out]
    seen_boxes = [o for o in abstract.objects if o.shape == "box" and not o.held_out]
    assert big.shape == "box" and big.colour in {o.colour for o in seen_boxes if "blue" in o.name}
    assert all(big.size[0] > o.size[0] for o in abstract.objects if not o.held_out), "larger than anything seen"


def test_dining_and_office_have_the_paper_objects(scenes) -> None:
    dining = {o.id for o in scenes["dining"].objects}
    assert {"plate", "fork", "knife", "spoon", "cup", "glass", "napkin", "bowl"} <= dining
    office = {o.id for o in scenes["office"].objects}
    assert {"monitor", "keyboard", "mouse", "computer", "lamp", "notepad", "pencil", "pen", "mug", "books", "laptop"} <= office
    assert (scenes["dining"].surface.width, scenes["dining"].surface.depth) == (1.2, 0.8)


@pytest.mark.parametrize("scene_id", ["abstract_1", "abstract_2"])
def test_abstract_scenes_split_evenly_by_shape_and_by_colour(scenes, scene_id: str) -> None:
    objects = [o for o in scenes[scene_id].objects if not o.held_out]
    assert 6 <= len(objects) <= 10
    for attribute in ("shape", "colour"):
        values = [getattr(o, attribute) for o in objects]
        assert len(set(values)) == 2 and values.count(values[0]) == len(values) / 2, attribute
    # sizes differ within every group, so a size order is visible in each line
    for attribute in ("shape", "colour"):
        for value in {getattr(o, attribute) for o in objects}:
            volumes = [o.size[0] * o.size[1] * o.size[2] for o in objects if getattr(o, attribute) == value]
            assert len(set(volumes)) == len(volumes)
    assert "shape" in scenes[scene_id].instructions and "colour" in scenes[scene_id].instructions


def test_every_real_object_name_is_in_the_glove_vocabulary(scenes, glove_vocabulary: set[str]) -> None:
    missing = [
        (scene.id, obj.id, word)
        for scene in scenes.values()
        if scene.kind == "real"
        for obj in scene.objects
        for word in obj.name.split()
        if word not in glove_vocabulary
    ]
    assert missing == []
    assert all(o.name == o.name.lower() for s in scenes.values() for o in s.objects)


def test_every_abstract_object_has_distinct_semantic_features(scenes) -> None:
    for scene in scenes.values():
        if scene.kind != "abstract":
            continue
        features = [tuple(semantic_features(o)) for o in scene.objects]
        assert len(set(features)) == len(features), scene.id
        assert all(sum(f[6:]) == 1 for f in features), "one-hot shape"


def test_camera_looks_at_the_surface_from_the_participant_side(scenes) -> None:
    for scene in scenes.values():
        assert scene.camera.position[1] < -scene.surface.depth / 2 and scene.camera.position[2] > 0.3


def _write(tmp_path: Path, name: str, data: dict) -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _dining_data() -> dict:
    return yaml.safe_load((SCENES_DIR / "dining.yaml").read_text())


def test_an_invalid_file_names_the_file_and_the_field(tmp_path: Path) -> None:
    data = _dining_data()
    data["id"] = "broken"
    data["objects"][2]["size"] = [0.02, -0.2, 0.01]
    path = _write(tmp_path, "broken.yaml", data)
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    assert f"{path}: objects.2.size.1:" in str(info.value)
    assert "greater than 0" in str(info.value)


def test_unknown_fields_bad_yaml_and_id_mismatch_are_reported(tmp_path: Path) -> None:
    data = _dining_data()
    data["id"] = "typo"
    data["objects"][0]["colur"] = "#ffffff"
    with pytest.raises(SceneFileError, match=r"typo.yaml: objects\.0\.colur: Extra inputs"):
        load_scene(_write(tmp_path, "typo.yaml", data))
    bad = tmp_path / "bad.yaml"
    bad.write_text("id: [unclosed\n")
    with pytest.raises(SceneFileError, match="bad.yaml: not valid YAML"):
        load_scene(bad)
    data = _dining_data()
    with pytest.raises(SceneFileError, match="other.yaml: id: scene id 'dining' must match"):
        load_scene(_write(tmp_path, "other.yaml", data))


def test_a_json_scene_file_loads(tmp_path: Path) -> None:
    data = _dining_data()
    data["id"] = "dining_json"
    path = tmp_path / "dining_json.json"
    path.write_text(json.dumps(data))
    assert load_scene(path).object("fork").name == "fork"


def _own_scene(folder: Path, scene_id: str, **changes: object) -> Path:
    data = _dining_data() | {"id": scene_id, "title": f"Our {scene_id}"} | changes
    folder.mkdir(parents=True, exist_ok=True)
    return _write(folder, f"{scene_id}.yaml", data)


def test_scene_folders_are_read_with_the_bundled_scenes(tmp_path: Path) -> None:
    _own_scene(tmp_path / "a", "kitchen")
    _own_scene(tmp_path / "b", "bedside")
    found = load_catalogue([tmp_path / "a", tmp_path / "b"])
    assert found.get("kitchen").title == "Our kitchen" and found.get("bedside").title == "Our bedside"
    assert found.entries["kitchen"].source == str(tmp_path / "a") and found.entries["dining"].source == "bundled"
    assert found.get("dining") == catalog()["dining"] and found.problems == {}
    with pytest.raises(KeyError, match="'nope' is not in the catalogue"):
        found.get("nope")


def test_an_edited_folder_file_is_seen_without_a_restart(tmp_path: Path) -> None:
    path = _own_scene(tmp_path, "kitchen")
    assert load_catalogue([tmp_path]).get("kitchen").title == "Our kitchen"
    data = yaml.safe_load(path.read_text()) | {"title": "Edited"}
    path.write_text(yaml.safe_dump(data))

    os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns + 1_000_000))  # a clearly later mtime
    assert load_catalogue([tmp_path]).get("kitchen").title == "Edited"


def test_an_id_with_two_definitions_is_refused_for_that_id_only(tmp_path: Path) -> None:
    _own_scene(tmp_path / "a", "dining")  # a bundled id, another definition
    _own_scene(tmp_path / "a", "kitchen")
    _own_scene(tmp_path / "b", "kitchen", title="Another kitchen")
    found = load_catalogue([tmp_path / "a", tmp_path / "b"])
    with pytest.raises(KeyError, match=r"'dining' has two different definitions \(bundled; .*a\).*its own id"):
        found.get("dining")
    with pytest.raises(KeyError, match="'kitchen' has two different definitions"):
        found.get("kitchen")
    assert found.get("office") == catalog()["office"]


def test_a_copy_of_a_scene_in_two_places_is_one_scene(tmp_path: Path) -> None:
    _own_scene(tmp_path / "a", "kitchen")
    _own_scene(tmp_path / "b", "kitchen", version=3)  # only the version differs: versions are assigned on storing
    found = load_catalogue([tmp_path / "a", tmp_path / "b"])
    assert found.get("kitchen").title == "Our kitchen" and found.problems == {}


def test_a_broken_folder_file_or_a_missing_folder_is_named(tmp_path: Path) -> None:
    _own_scene(tmp_path, "broken", surface={"width": -1, "depth": 1})
    found = load_catalogue([tmp_path, tmp_path / "missing"])
    with pytest.raises(KeyError, match=r"broken.yaml: surface.width: Input should be greater than 0"):
        found.get("broken")
    assert found.problems[str(tmp_path / "missing")] == f"scene folder {tmp_path / 'missing'} does not exist"
    assert found.get("dining") == catalog()["dining"]
