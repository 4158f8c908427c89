"""The bundled scene files: validity, the paper's scenes, error messages, the CLI."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
import yaml

from sim_scenes import commands
from sim_scenes.catalog import PAPER_SCENES, SCENES_DIR, SceneFileError, catalog, get_scene, load_scene, scene_files
from sim_scenes.schema import semantic_features

BUNDLED = scene_files()


def test_catalogue_holds_the_paper_scenes_and_one_of_our_own(scenes) -> None:  # noqa: ANN001
    assert set(PAPER_SCENES) <= set(scenes)
    assert len(set(scenes) - set(PAPER_SCENES)) >= 1
    assert get_scene("dining") is scenes["dining"]
    with pytest.raises(KeyError, match="unknown scene 'nope'"):
        get_scene("nope")


@pytest.mark.parametrize("path", BUNDLED, ids=[p.stem for p in BUNDLED])
def test_every_bundled_file_validates_including_mesh_builders(path: Path) -> None:
    scene = load_scene(path)
    assert scene.id == path.stem
    assert commands.validate_files([path]) == []


def test_held_out_objects_for_the_unseen_object_experiment(scenes) -> None:  # noqa: ANN001
    office_held = [o for o in scenes["office"].objects if o.held_out]
    assert [o.name for o in office_held] == ["laptop"]
    abstract = scenes["abstract_1"]
    (big,) = [o for o in abstract.objects if o.held_out]
    seen_boxes = [o for o in abstract.objects if o.shape == "box" and not o.held_out]
    assert big.shape == "box" and big.colour in {o.colour for o in seen_boxes if "blue" in o.name}
    assert all(big.size[0] > o.size[0] for o in abstract.objects if not o.held_out), "larger than anything seen"


def test_dining_and_office_have_the_paper_objects(scenes) -> None:  # noqa: ANN001
    dining = {o.id for o in scenes["dining"].objects}
    assert {"plate", "fork", "knife", "spoon", "cup", "glass", "napkin", "bowl"} <= dining
    office = {o.id for o in scenes["office"].objects}
    assert {"monitor", "keyboard", "mouse", "computer", "lamp", "notepad", "pencil", "pen", "mug", "books", "laptop"} <= office
    assert (scenes["dining"].surface.width, scenes["dining"].surface.depth) == (1.2, 0.8)


@pytest.mark.parametrize("scene_id", ["abstract_1", "abstract_2"])
def test_abstract_scenes_split_evenly_by_shape_and_by_colour(scenes, scene_id: str) -> None:  # noqa: ANN001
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


def test_every_real_object_name_is_in_the_glove_vocabulary(scenes, glove_vocabulary: set[str]) -> None:  # noqa: ANN001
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


def test_every_abstract_object_has_distinct_semantic_features(scenes) -> None:  # noqa: ANN001
    for scene in scenes.values():
        if scene.kind != "abstract":
            continue
        features = [tuple(semantic_features(o)) for o in scene.objects]
        assert len(set(features)) == len(features), scene.id
        assert all(sum(f[6:]) == 1 for f in features), "one-hot shape"


def test_camera_looks_at_the_surface_from_the_participant_side(scenes) -> None:  # noqa: ANN001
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


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    commands.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_validate_command_exit_status_and_messages(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["scenes", "validate"]) == 0
    assert f"{len(BUNDLED)} of {len(BUNDLED)} scene file(s) valid" in capsys.readouterr().out
    data = _dining_data()
    data["id"] = "bad_builder"
    data["objects"][1]["mesh"] = {"builder": "forkk"}
    path = _write(tmp_path, "bad_builder.yaml", data)
    assert _run(["scenes", "validate", str(path), str(SCENES_DIR / "office.yaml")]) == 1
    captured = capsys.readouterr()
    assert f"{path}: objects.1.mesh.builder: unknown builder 'forkk'" in captured.err
    assert "1 of 2 scene file(s) valid" in captured.out


def test_list_command_shows_every_scene(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["scenes", "list"]) == 0
    out = capsys.readouterr().out
    for scene_id in catalog():
        assert scene_id in out
    assert "held out: laptop" in out
