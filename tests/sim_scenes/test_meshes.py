"""Meshes: every catalogue object builds, fits its size box, is coloured; GLB cache; files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from sim_scenes.catalog import catalog
from sim_scenes.meshes import BUILDERS, build_mesh, mesh_glb_path, mesh_key, surface_glb_path, surface_mesh
from sim_scenes.schema import Mesh, SceneObject

OBJECTS = [(scene.id, obj) for scene in catalog().values() for obj in scene.objects]


@pytest.mark.parametrize(("scene_id", "obj"), OBJECTS, ids=[f"{s}-{o.id}" for s, o in OBJECTS])
def test_catalogue_meshes_build_in_the_local_frame_and_fit_their_size(scene_id: str, obj: SceneObject) -> None:
    mesh = build_mesh(obj)
    lo, hi = mesh.bounds
    assert np.allclose(hi - lo, obj.size, atol=1e-6)
    assert np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-6) and abs(lo[2]) < 1e-9
    colours = mesh.visual.vertex_colors
    assert colours.shape == (len(mesh.vertices), 4)
    main = np.round(np.array(trimesh.visual.color.hex_to_rgba(obj.colour)[:3]))
    assert (np.abs(colours[:, :3].astype(int) - main).sum(axis=1) <= 3).any(), "the object's colour is used"


def test_every_builder_has_detail_beyond_a_box() -> None:
    obj = SceneObject(id="x", name="x", label="x", mesh=Mesh(builder="box"), size=(0.1, 0.1, 0.1))
    for name in BUILDERS:
        mesh = build_mesh(obj.model_copy(update={"mesh": Mesh(builder=name)}))
        if name not in {"box", "cylinder", "sphere", "cone", "capsule", "torus"}:
            assert len(mesh.faces) > 12, name


def test_unknown_builder_is_an_error() -> None:
    obj = SceneObject(id="x", name="x", label="x", mesh=Mesh(builder="nope"), size=(0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="unknown mesh builder 'nope'"):
        build_mesh(obj)


def test_glb_cache_builds_once_and_round_trips(tmp_path: Path) -> None:
    fork = catalog()["dining"].object("fork")
    path = mesh_glb_path(fork, cache_dir=tmp_path)
    assert path.parent == tmp_path and path.suffix == ".glb"
    stamp = path.stat().st_mtime_ns
    assert mesh_glb_path(fork, cache_dir=tmp_path) == path and path.stat().st_mtime_ns == stamp
    loaded = trimesh.load(path, force="mesh")
    # viser's add_mesh_trimesh exports exactly this GLB, so add_glb(path) shows the same mesh
    assert np.allclose(loaded.bounds[1] - loaded.bounds[0], fork.size, atol=1e-4)
    # a different colour or size is a different cache entry
    assert mesh_key(fork.model_copy(update={"colour": "#000000"})) != mesh_key(fork)
    assert mesh_key(fork.model_copy(update={"id": "other"})) == mesh_key(fork)


def test_a_mesh_file_is_loaded_and_scaled_uniformly_into_its_size(tmp_path: Path) -> None:
    source = trimesh.creation.box(extents=(2.0, 1.0, 1.0))
    source.apply_translation((5, 5, 5))
    file = tmp_path / "slab.stl"
    source.export(file)
    obj = SceneObject(id="slab", name="slab", label="Slab", mesh=Mesh(file="slab.stl"), size=(0.2, 0.2, 0.2))
    mesh = build_mesh(obj, base_dir=tmp_path)  # relative to the scene's folder
    assert np.allclose(mesh.bounds[1] - mesh.bounds[0], (0.2, 0.1, 0.1), atol=1e-6)
    assert abs(mesh.bounds[0][2]) < 1e-9
    assert mesh_glb_path(obj, cache_dir=tmp_path / "cache", base_dir=tmp_path).exists()


def test_surface_mesh_top_at_zero_with_legs_to_the_floor() -> None:
    for scene in catalog().values():
        mesh = surface_mesh(scene)
        lo, hi = mesh.bounds
        assert abs(hi[2]) < 1e-9
        assert np.allclose(hi[:2] - lo[:2], (scene.surface.width, scene.surface.depth))
        expected_bottom = -scene.surface.height if scene.surface.legs else -scene.surface.thickness
        assert abs(lo[2] - expected_bottom) < 1e-9


def test_surface_glb(tmp_path: Path) -> None:
    assert surface_glb_path(catalog()["office"], cache_dir=tmp_path).stat().st_size > 0
