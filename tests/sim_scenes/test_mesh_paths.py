"""Mesh files resolve only inside the allowed roots (the scene's folder, the bundled meshes, the
scene and mesh folders of the environment); paths a scene may not name are refused naming the
object; a file trimesh cannot read is a ValueError naming the object."""

from __future__ import annotations

from pathlib import Path

import pytest
import trimesh
import yaml

from sim_scenes.catalog import mesh_file_problems, validate_files
from sim_scenes.meshes import build_mesh, resolve_mesh_file
from sim_scenes.schema import Mesh, Scene, SceneObject

REFUSED = ["/etc/passwd", "../../../../etc/passwd", "meshes/../../secret.stl", "~/secret.stl", "C:/secret.stl", "a\\..\\b.stl"]


def mesh_object(file: str) -> SceneObject:
    return SceneObject(id="slab", name="slab", label="Slab", mesh=Mesh(file=file), size=(0.2, 0.2, 0.2))


def stl(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=(1.0, 1.0, 1.0)).export(path)
    return path


@pytest.fixture(autouse=True)
def no_folders_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("TIDYSIM_SCENE_DIRS", raising=False)
    monkeypatch.delenv("TIDYSIM_MESH_DIRS", raising=False)


@pytest.mark.parametrize("file", REFUSED)
def test_a_path_out_of_the_scene_folder_is_refused_naming_the_object(file: str, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="object 'slab': mesh file"):
        resolve_mesh_file(mesh_object(file), base_dir=tmp_path)
    with pytest.raises(ValueError, match="object 'slab'"):
        build_mesh(mesh_object(file), base_dir=tmp_path)
    scene_file = tmp_path / "lab" / "counter.yaml"
    scene_file.parent.mkdir()
    scene_file.write_text(
        yaml.safe_dump(
            {
                "id": "counter",
                "title": "Counter",
                "kind": "real",
                "instructions": "Tidy up.",
                "surface": {"width": 1.0, "depth": 0.6},
                "objects": [{"id": "slab", "name": "slab", "label": "Slab", "mesh": {"file": file}, "size": [0.2, 0.2, 0.2]}],
            }
        )
    )
    problems = validate_files([scene_file])
    assert len(problems) == 1 and "objects.0.mesh.file: object 'slab': mesh file" in problems[0], problems
    scene = Scene.model_validate(yaml.safe_load(scene_file.read_text()))
    assert [i for i, _ in mesh_file_problems(scene)] == [0]
    assert "scene 'counter', object 'slab'" in mesh_file_problems(scene)[0][1]


def test_the_roots_are_the_scene_folder_the_bundled_meshes_and_the_configured_folders(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    stl(tmp_path / "scenes" / "parts" / "slab.stl")
    stl(tmp_path / "meshes" / "slab.stl")
    stl(tmp_path / "elsewhere" / "only_here.stl")
    beside = resolve_mesh_file(mesh_object("parts/slab.stl"), base_dir=tmp_path / "scenes")
    assert beside == tmp_path / "scenes" / "parts" / "slab.stl"
    with pytest.raises(FileNotFoundError, match="object 'slab': mesh file 'slab.stl' is in none of the mesh folders"):
        resolve_mesh_file(mesh_object("slab.stl"))  # not in the bundled meshes, no folder configured
    monkeypatch.setenv("TIDYSIM_MESH_DIRS", str(tmp_path / "meshes"))
    assert resolve_mesh_file(mesh_object("slab.stl")) == tmp_path / "meshes" / "slab.stl"
    monkeypatch.setenv("TIDYSIM_SCENE_DIRS", str(tmp_path / "scenes"))
    assert resolve_mesh_file(mesh_object("parts/slab.stl")) == tmp_path / "scenes" / "parts" / "slab.stl"
    with pytest.raises(FileNotFoundError):
        resolve_mesh_file(mesh_object("only_here.stl"))


def test_a_symbolic_link_out_of_its_root_is_not_followed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    secret = stl(tmp_path / "private" / "secret.stl")
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "innocent.stl").symlink_to(secret)
    monkeypatch.setenv("TIDYSIM_MESH_DIRS", str(tmp_path / "meshes"))
    with pytest.raises(FileNotFoundError, match="object 'slab'"):
        resolve_mesh_file(mesh_object("innocent.stl"))


def test_a_file_trimesh_cannot_read_is_an_error_naming_the_object(tmp_path: Path) -> None:
    (tmp_path / "broken.stl").write_bytes(b"solid x\nfacet normal oops\n" + bytes(range(256)) * 4)
    (tmp_path / "notes.txt").write_text("not a mesh")
    for name in ("broken.stl", "notes.txt"):
        with pytest.raises(ValueError, match=f"object 'slab': .*{name}"):
            build_mesh(mesh_object(name), base_dir=tmp_path)
