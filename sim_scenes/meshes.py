"""Object meshes: named builders made of trimesh primitives, mesh files, and a GLB cache.

Every mesh is returned in the object's local frame: footprint centred on the origin, resting on
z = 0, local axes matching the scene's at yaw 0 (+y points away from the participant). A
builder's mesh is stretched to exactly the object's `size`; a mesh file is scaled uniformly
to fit inside it. Colours are per-vertex (they survive GLB export and viser's
`add_mesh_trimesh`); the object's `colour` is the main colour, details use fixed colours.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import trimesh

from sim_scenes.catalog import mesh_path_problem
from sim_scenes.schema import Scene, SceneObject, hex_to_rgb

# Bump when any builder changes, so cached GLBs are rebuilt.
MESH_VERSION = 1
SCENES_DIR = Path(__file__).resolve().parent

RGB = tuple[float, float, float]
Builder = Callable[[RGB], trimesh.Trimesh]

METAL: RGB = (0.72, 0.74, 0.78)
BLACK: RGB = (0.08, 0.08, 0.09)
WHITE: RGB = (0.96, 0.96, 0.95)
SCREEN: RGB = (0.10, 0.16, 0.26)


# --- primitive parts -------------------------------------------------------------------------


def _coloured(mesh: trimesh.Trimesh, rgb: Sequence[float], alpha: float = 1.0) -> trimesh.Trimesh:
    rgba = np.array([*rgb, alpha]) * 255
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(rgba.astype(np.uint8), (len(mesh.vertices), 1)))
    return mesh


def _at(mesh: trimesh.Trimesh, centre: Sequence[float]) -> trimesh.Trimesh:
    mesh.apply_translation(centre)
    return mesh


def box(extents: Sequence[float], centre: Sequence[float], rgb: RGB) -> trimesh.Trimesh:
    return _coloured(_at(trimesh.creation.box(extents=extents), centre), rgb)


def cylinder(
    radius: float, height: float, centre: Sequence[float], rgb: RGB, axis: str = "z", sections: int = 32
) -> trimesh.Trimesh:
    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    _turn_to_axis(mesh, axis)
    return _coloured(_at(mesh, centre), rgb)


def ellipsoid(radii: Sequence[float], centre: Sequence[float], rgb: RGB, flat_bottom: bool = False) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=3)
    mesh.apply_scale(radii)
    if flat_bottom:  # squash the lower half onto z = 0 (a mouse, a soap bar)
        vertices = mesh.vertices.copy()
        vertices[:, 2] = np.maximum(vertices[:, 2], 0.0)
        mesh = trimesh.Trimesh(vertices, mesh.faces, process=False)
    return _coloured(_at(mesh, centre), rgb)


def cone(radius: float, height: float, centre: Sequence[float], rgb: RGB, axis: str = "z") -> trimesh.Trimesh:
    """A cone with its base at `centre` pointing along +axis (-axis for a leading '-')."""
    mesh = trimesh.creation.cone(radius=radius, height=height, sections=32)
    _turn_to_axis(mesh, axis)
    return _coloured(_at(mesh, centre), rgb)


def lathe(profile: Sequence[tuple[float, float]], rgb: RGB, alpha: float = 1.0) -> trimesh.Trimesh:
    """A solid of revolution about +z from (radius, z) points: plates, bowls, cups, bottles."""
    mesh = trimesh.creation.revolve(np.asarray(profile, dtype=float), sections=40)
    return _coloured(mesh, rgb, alpha)


def hull(points: Sequence[Sequence[float]], rgb: RGB) -> trimesh.Trimesh:
    return _coloured(trimesh.Trimesh(vertices=np.asarray(points, dtype=float)).convex_hull, rgb)


def slab(outline: Sequence[tuple[float, float]], bottom: float, top: float, rgb: RGB) -> trimesh.Trimesh:
    """A flat piece: the hull of an (x, y) outline at the heights `bottom` and `top`."""
    return hull([(x, y, z) for z in (bottom, top) for x, y in outline], rgb)


def rod(start: Sequence[float], end: Sequence[float], radius: float, rgb: RGB) -> trimesh.Trimesh:
    """A cylinder from `start` to `end` (lamp arms)."""
    start_, end_ = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    mesh = trimesh.creation.cylinder(radius=radius, segment=np.stack([start_, end_]), sections=16)
    return _coloured(mesh, rgb)


def _turn_to_axis(mesh: trimesh.Trimesh, axis: str) -> None:
    sign = -1.0 if axis.startswith("-") else 1.0
    direction = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}[axis.lstrip("-")]
    mesh.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], sign * np.asarray(direction, dtype=float)))


def _rotated(mesh: trimesh.Trimesh, angle: float, axis: Sequence[float], point: Sequence[float] = (0, 0, 0)) -> trimesh.Trimesh:
    mesh.apply_transform(trimesh.transformations.rotation_matrix(angle, axis, point))
    return mesh


def _join(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    joined = trimesh.util.concatenate(parts)  # typed Geometry: meshes join into one Trimesh
    if not isinstance(joined, trimesh.Trimesh):
        raise TypeError(f"joining {len(parts)} meshes gave a {type(joined).__name__}")
    return joined


def _shade(rgb: RGB, factor: float) -> RGB:
    r, g, b = (float(np.clip(c * factor, 0, 1)) for c in rgb)
    return r, g, b


# --- abstract primitives ---------------------------------------------------------------------


def _box(c: RGB) -> trimesh.Trimesh:
    return box((1, 1, 1), (0, 0, 0.5), c)


def _cylinder(c: RGB) -> trimesh.Trimesh:
    return cylinder(0.5, 1, (0, 0, 0.5), c, sections=48)


def _sphere(c: RGB) -> trimesh.Trimesh:
    return ellipsoid((0.5, 0.5, 0.5), (0, 0, 0.5), c)


def _cone(c: RGB) -> trimesh.Trimesh:
    return cone(0.5, 1, (0, 0, 0), c)


def _capsule(c: RGB) -> trimesh.Trimesh:
    return _coloured(_at(trimesh.creation.capsule(height=1.0, radius=0.5), (0, 0, 1.0)), c)


def _torus(c: RGB) -> trimesh.Trimesh:
    return _coloured(_at(trimesh.creation.torus(major_radius=0.35, minor_radius=0.15), (0, 0, 0.15)), c)


# --- dining ----------------------------------------------------------------------------------
# Cutlery lies along y with the handle towards the participant (-y) and a slight tilt, so it
# has some height like real cutlery resting on its bowl or tines.


def _fork(c: RGB) -> trimesh.Trimesh:
    parts = [box((0.012, 0.11, 0.004), (0, -0.04, 0.002), c), box((0.008, 0.03, 0.003), (0, 0.03, 0.0015), c)]
    parts.append(box((0.026, 0.014, 0.003), (0, 0.05, 0.0015), c))  # tine root
    for x in (-0.0105, -0.0035, 0.0035, 0.0105):
        parts.append(box((0.004, 0.045, 0.003), (x, 0.078, 0.0015), c))
    return _rotated(_join(parts), -0.05, (1, 0, 0))


def _knife(c: RGB) -> trimesh.Trimesh:
    handle = box((0.018, 0.09, 0.009), (0, -0.065, 0.0045), _shade(c, 0.8))
    # blade: straight back on +x, cutting edge curving into the tip
    blade = slab([(0.009, -0.02), (0.009, 0.11), (-0.009, -0.02), (-0.006, 0.08), (0.004, 0.12)], 0, 0.002, c)
    return _rotated(_join([handle, blade]), -0.03, (1, 0, 0))


def _spoon(c: RGB) -> trimesh.Trimesh:
    handle = box((0.012, 0.12, 0.003), (0, -0.03, 0.0015), c)
    bowl = ellipsoid((0.018, 0.03, 0.008), (0, 0.06, 0.008), c, flat_bottom=True)
    return _rotated(_join([handle, bowl]), -0.06, (1, 0, 0))


def _plate(c: RGB) -> trimesh.Trimesh:
    return lathe(
        [(0, 0.0), (0.08, 0.0), (0.09, 0.004), (0.13, 0.018), (0.135, 0.02), (0.132, 0.022), (0.09, 0.009), (0, 0.009)], c
    )


def _bowl(c: RGB) -> trimesh.Trimesh:
    outside = [(0, 0), (0.045, 0), (0.05, 0.008), (0.07, 0.035), (0.08, 0.065)]  # foot, wall, up to the rim
    inside = [(0.075, 0.065), (0.063, 0.035), (0.045, 0.014), (0, 0.012)]
    return lathe([*outside, *inside], c)


def _cup_body(c: RGB, radius: float, height: float, handle_height: float, handle_size: float) -> list[trimesh.Trimesh]:
    body = lathe([(0, 0), (radius * 0.85, 0), (radius, height), (radius * 0.9, height), (radius * 0.78, 0.006), (0, 0.006)], c)
    handle = _coloured(trimesh.creation.torus(major_radius=handle_size, minor_radius=handle_size * 0.28), c)
    _rotated(handle, np.pi / 2, (1, 0, 0))  # ring in the x-z plane
    handle.apply_translation((radius + handle_size * 0.55, 0, handle_height))
    return [body, handle]


def _cup(c: RGB) -> trimesh.Trimesh:
    saucer = lathe([(0, 0), (0.07, 0.0), (0.075, 0.008), (0, 0.008)], WHITE)
    parts = _cup_body(c, 0.04, 0.06, 0.04, 0.017)
    for part in parts:
        part.apply_translation((0, 0, 0.008))
    return _join([saucer, *parts])


def _mug(c: RGB) -> trimesh.Trimesh:
    return _join(_cup_body(c, 0.042, 0.095, 0.05, 0.024))


def _glass(c: RGB) -> trimesh.Trimesh:
    return lathe([(0, 0), (0.032, 0), (0.0375, 0.12), (0.034, 0.12), (0.029, 0.012), (0, 0.012)], c, alpha=0.55)


def _napkin(c: RGB) -> trimesh.Trimesh:
    # folded square with a triangular top fold
    base = box((0.16, 0.16, 0.008), (0, 0, 0.004), c)
    fold = slab([(-0.08, -0.08), (0.08, -0.08), (-0.08, 0.08)], 0.008, 0.012, _shade(c, 0.85))
    return _join([base, fold])


def _shaker(c: RGB) -> trimesh.Trimesh:
    body = lathe([(0, 0), (0.02, 0), (0.018, 0.06), (0, 0.06)], c, alpha=0.9)
    cap = lathe([(0, 0.06), (0.019, 0.06), (0.017, 0.075), (0.008, 0.085), (0, 0.085)], METAL)
    return _join([body, cap])


# --- office ----------------------------------------------------------------------------------


def _monitor(c: RGB) -> trimesh.Trimesh:
    base = box((0.22, 0.18, 0.012), (0, 0.02, 0.006), c)
    neck = box((0.05, 0.025, 0.16), (0, 0.05, 0.09), c)
    frame = box((0.56, 0.03, 0.33), (0, 0.02, 0.285), c)
    screen = box((0.53, 0.004, 0.30), (0, 0.004, 0.287), SCREEN)  # faces the participant (-y)
    return _join([base, neck, frame, screen])


def _keyboard(c: RGB) -> trimesh.Trimesh:
    parts = [box((0.44, 0.14, 0.015), (0, 0, 0.0075), c)]
    key = _shade(c, 1.9)
    for row in range(4):
        y = -0.04 + row * 0.026
        for col in range(15):
            parts.append(box((0.021, 0.020, 0.01), (-0.196 + col * 0.028, y, 0.018), key))
    parts.append(box((0.13, 0.02, 0.01), (-0.03, -0.062 + 0.0, 0.018), key))  # space bar
    return _join(parts)


def _mouse(c: RGB) -> trimesh.Trimesh:
    body = ellipsoid((0.0325, 0.055, 0.04), (0, 0, 0), c, flat_bottom=True)
    split = box((0.0015, 0.035, 0.004), (0, 0.03, 0.031), BLACK)
    wheel = cylinder(0.006, 0.004, (0, 0.03, 0.035), (0.5, 0.5, 0.52), axis="x")
    return _join([body, split, wheel])


def _desktop_tower(c: RGB) -> trimesh.Trimesh:
    case = box((0.19, 0.42, 0.42), (0, 0, 0.21), c)
    bay = box((0.15, 0.004, 0.04), (0, -0.211, 0.36), BLACK)  # front faces the participant
    button = cylinder(0.012, 0.006, (0, -0.212, 0.29), (0.25, 0.55, 0.95), axis="y")
    vents = [box((0.12, 0.003, 0.006), (0, -0.2105, 0.06 + i * 0.018), _shade(c, 0.6)) for i in range(5)]
    return _join([case, bay, button, *vents])


def _lamp(c: RGB) -> trimesh.Trimesh:
    """Base at -x, the arm reaching over to +x (local +x is 'towards the work')."""
    elbow, tip = (-0.02, 0, 0.34), (0.1, 0, 0.29)
    base = cylinder(0.055, 0.02, (-0.06, 0, 0.01), _shade(c, 0.55))
    lower = rod((-0.06, 0, 0.02), elbow, 0.008, c)
    upper = rod(elbow, tip, 0.007, c)
    joint = ellipsoid((0.012, 0.012, 0.012), elbow, _shade(c, 0.55))
    head = cone(0.04, 0.07, (0, 0, 0), c, axis="z")
    head.apply_translation((tip[0], 0, tip[2] - 0.06))
    bulb = ellipsoid((0.016, 0.016, 0.016), (tip[0], 0, tip[2] - 0.062), (1.0, 0.95, 0.7))
    return _join([base, lower, upper, joint, head, bulb])


def _notepad(c: RGB) -> trimesh.Trimesh:
    pages = box((0.15, 0.20, 0.01), (0, -0.005, 0.005), c)
    # Rings 4 mm across: a few sections each look the same as the default 32 x 32 (2048 faces a ring).
    spiral = [_coloured(trimesh.creation.torus(0.004, 0.001, major_sections=12, minor_sections=6), METAL) for _ in range(12)]
    for i, ring in enumerate(spiral):
        _rotated(ring, np.pi / 2, (0, 1, 0))
        ring.apply_translation((-0.066 + i * 0.012, 0.1, 0.006))
    lines = [box((0.13, 0.001, 0.0004), (0, -0.09 + i * 0.012, 0.0102), (0.55, 0.65, 0.85)) for i in range(14)]
    return _join([pages, *spiral, *lines])


def _pencil(c: RGB) -> trimesh.Trimesh:
    body = cylinder(0.004, 0.15, (0, -0.01, 0.004), c, axis="y", sections=6)
    wood = cone(0.004, 0.02, (0, 0.065, 0.004), (0.87, 0.72, 0.53), axis="y")
    eraser = cylinder(0.004, 0.012, (0, -0.091, 0.004), (0.93, 0.55, 0.6), axis="y")
    band = cylinder(0.0042, 0.006, (0, -0.082, 0.004), METAL, axis="y")
    return _join([body, wood, eraser, band])


def _pen(c: RGB) -> trimesh.Trimesh:
    body = cylinder(0.005, 0.12, (0, -0.005, 0.006), c, axis="y")
    tip = cone(0.005, 0.015, (0, 0.055, 0.006), METAL, axis="y")
    clip = box((0.002, 0.04, 0.002), (0, -0.045, 0.011), METAL)
    return _join([body, tip, clip])


def _books(c: RGB) -> trimesh.Trimesh:
    """A stack of three books, largest at the bottom, spines towards -x."""
    parts, z = [], 0.0
    covers = [c, (0.55, 0.2, 0.2), (0.25, 0.45, 0.3)]
    board = 0.003
    for (w, d, h), colour in zip([(0.17, 0.24, 0.045), (0.155, 0.225, 0.04), (0.14, 0.2, 0.035)], covers):
        parts.append(box((w, d, board), (0, 0, z + board / 2), colour))  # back cover
        parts.append(box((w, d, board), (0, 0, z + h - board / 2), colour))  # front cover
        parts.append(box((board * 2, d, h), (-w / 2 + board, 0, z + h / 2), colour))  # spine
        parts.append(box((w - 0.006, d - 0.006, h - 2 * board), (0.0, 0, z + h / 2), (0.95, 0.93, 0.85)))  # pages
        z += h
    return _join(parts)


def _laptop(c: RGB) -> trimesh.Trimesh:
    base = box((0.33, 0.23, 0.016), (0, -0.01, 0.008), c)
    keys = box((0.28, 0.1, 0.002), (0, 0.02, 0.017), BLACK)
    pad = box((0.09, 0.06, 0.001), (0, -0.075, 0.0165), _shade(c, 0.85))
    lid = box((0.33, 0.008, 0.22), (0, 0, 0.11), c)
    screen = box((0.3, 0.002, 0.19), (0, -0.005, 0.11), SCREEN)
    hinge = (0, 0.1, 0.016)
    lid_parts = [_rotated(p, -0.28, (1, 0, 0)) for p in (lid, screen)]  # opened to ~106 degrees
    for p in lid_parts:
        p.apply_translation(hinge)
    return _join([base, keys, pad, *lid_parts])


# --- bathroom --------------------------------------------------------------------------------


def _toothbrush(c: RGB) -> trimesh.Trimesh:
    handle = box((0.012, 0.15, 0.008), (0, -0.02, 0.004), c)
    head = box((0.012, 0.028, 0.006), (0, 0.072, 0.003), c)
    bristles = box((0.01, 0.024, 0.014), (0, 0.072, 0.013), WHITE)
    return _join([handle, head, bristles])


def _tube(c: RGB) -> trimesh.Trimesh:
    # round at the cap (-y), pressed flat towards the crimped end (+y)
    cap_end = [(-0.015, -0.07, 0), (0.015, -0.07, 0), (-0.015, -0.07, 0.03), (0.015, -0.07, 0.03)]
    crimped_end = [(-0.0225, 0.07, 0.016), (0.0225, 0.07, 0.016), (-0.0225, 0.075, 0.018), (0.0225, 0.075, 0.018)]
    body = hull([*cap_end, *crimped_end], c)
    cap = cylinder(0.011, 0.018, (0, -0.079, 0.015), (0.2, 0.45, 0.85), axis="y")
    stripe = box((0.031, 0.03, 0.002), (0, -0.03, 0.0285), (0.2, 0.45, 0.85))
    return _join([body, cap, stripe])


def _soap(c: RGB) -> trimesh.Trimesh:
    return ellipsoid((0.045, 0.03, 0.03), (0, 0, 0), c, flat_bottom=True)


def _towel(c: RGB) -> trimesh.Trimesh:
    layers = [box((0.22, 0.14 - i * 0.004, 0.018), (0, 0, 0.009 + i * 0.02), _shade(c, 1.0 - 0.06 * i)) for i in range(3)]
    stripe = box((0.222, 0.02, 0.05), (0, 0.04, 0.03), WHITE)
    return _join([*layers, stripe])


def _bottle(c: RGB) -> trimesh.Trimesh:
    body = lathe([(0, 0), (0.035, 0), (0.035, 0.15), (0.015, 0.18), (0, 0.18)], c)
    cap = cylinder(0.013, 0.03, (0, 0, 0.195), WHITE)
    label = cylinder(0.0355, 0.06, (0, 0, 0.07), WHITE)
    return _join([body, cap, label])


def _comb(c: RGB) -> trimesh.Trimesh:
    spine = box((0.18, 0.012, 0.006), (0, 0.016, 0.003), c)
    teeth = [box((0.0025, 0.033, 0.004), (-0.085 + i * 0.0055, -0.007, 0.002), c) for i in range(32)]
    return _join([spine, *teeth])


def _razor(c: RGB) -> trimesh.Trimesh:
    handle = box((0.014, 0.12, 0.012), (0, -0.015, 0.006), c)
    head = box((0.04, 0.018, 0.012), (0, 0.06, 0.006), (0.2, 0.2, 0.22))
    blade = box((0.036, 0.004, 0.002), (0, 0.06, 0.0125), METAL)
    return _join([handle, head, blade])


BUILDERS: dict[str, Builder] = {
    "box": _box,
    "cylinder": _cylinder,
    "sphere": _sphere,
    "cone": _cone,
    "capsule": _capsule,
    "torus": _torus,
    "fork": _fork,
    "knife": _knife,
    "spoon": _spoon,
    "plate": _plate,
    "bowl": _bowl,
    "cup": _cup,
    "glass": _glass,
    "napkin": _napkin,
    "shaker": _shaker,
    "monitor": _monitor,
    "keyboard": _keyboard,
    "mouse": _mouse,
    "desktop_tower": _desktop_tower,
    "lamp": _lamp,
    "notepad": _notepad,
    "pencil": _pencil,
    "pen": _pen,
    "mug": _mug,
    "books": _books,
    "laptop": _laptop,
    "toothbrush": _toothbrush,
    "tube": _tube,
    "soap": _soap,
    "towel": _towel,
    "bottle": _bottle,
    "comb": _comb,
    "razor": _razor,
}


# --- fitting and loading ---------------------------------------------------------------------


def _fit(mesh: trimesh.Trimesh, size: Sequence[float], stretch: bool) -> trimesh.Trimesh:
    """Footprint centred on the origin, resting on z = 0, scaled to `size` (stretch) or
    uniformly to the largest scale that fits inside it."""
    lo, hi = mesh.bounds
    mesh.apply_translation((-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]))
    extent = np.maximum(hi - lo, 1e-9)
    ratio = np.asarray(size, dtype=float) / extent
    mesh.apply_scale(ratio if stretch else np.full(3, ratio.min()))
    return mesh


# --- where mesh files may be ----------------------------------------------------------------
#
# A scene names a mesh file by a path relative to its own folder. Scenes reach the server from
# anyone with a researcher key (an import), so a path is looked up only inside these roots: the
# scene's own folder (when known: `scenes validate` / `add`), the bundled meshes, the scene
# folders of TIDYSIM_SCENE_DIRS and the mesh folders of TIDYSIM_MESH_DIRS (`:`-separated, read
# from the environment like TIDYSIM_MESH_CACHE). A path that is absolute or climbs out with `..`
# is refused outright; one that reaches outside its root through a symbolic link is not found.
BUNDLED_MESHES = SCENES_DIR / "meshes"


def mesh_roots(base_dir: Path | None = None) -> list[tuple[Path, Path]]:
    """(folder a path is relative to, folder it must stay inside), in the order they are tried."""
    roots = [(base_dir, base_dir)] if base_dir is not None and base_dir != SCENES_DIR else []
    roots.append((SCENES_DIR, BUNDLED_MESHES))  # bundled scenes name "meshes/<file>"
    for variable in ("TIDYSIM_SCENE_DIRS", "TIDYSIM_MESH_DIRS"):
        roots += [(Path(d), Path(d)) for d in os.environ.get(variable, "").split(":") if d]
    return roots


def resolve_mesh_file(obj: SceneObject, base_dir: Path | None = None) -> Path:
    """The object's mesh file inside the allowed roots; ValueError for a path a scene may not
    name, FileNotFoundError (naming the object) where none of the roots has it."""
    assert obj.mesh.file is not None
    problem = mesh_path_problem(obj.mesh.file)
    if problem is not None:
        raise ValueError(f"object {obj.id!r}: {problem}")
    for relative_to, inside in mesh_roots(base_dir):
        candidate = (relative_to / obj.mesh.file).resolve()
        if candidate.is_relative_to(inside.resolve()) and candidate.is_file():
            return candidate
    raise FileNotFoundError(f"object {obj.id!r}: mesh file {obj.mesh.file!r} is in none of the mesh folders")


def build_mesh(obj: SceneObject, base_dir: Path | None = None) -> trimesh.Trimesh:
    """The object's coloured mesh in its local frame (see the module docstring). Mesh files
    are looked up in the allowed roots (`resolve_mesh_file`); one trimesh cannot read is a
    ValueError naming the object."""
    colour = hex_to_rgb(obj.colour)
    if obj.mesh.builder is not None:
        try:
            builder = BUILDERS[obj.mesh.builder]
        except KeyError:
            raise ValueError(
                f"object {obj.id!r}: unknown mesh builder {obj.mesh.builder!r} (known: {', '.join(sorted(BUILDERS))})"
            ) from None
        return _fit(builder(colour), obj.size, stretch=True)
    path = resolve_mesh_file(obj, base_dir)
    try:
        loaded = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many kinds for a file it cannot parse
        raise ValueError(f"object {obj.id!r}: cannot read mesh file {obj.mesh.file!r}: {type(exc).__name__}: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"object {obj.id!r}: mesh file {obj.mesh.file!r} holds no triangles")
    if loaded.visual is None or not loaded.visual.kind:  # an uncoloured file takes the object's colour
        _coloured(loaded, colour)
    return _fit(loaded, obj.size, stretch=False)


def surface_mesh(scene: Scene) -> trimesh.Trimesh:
    """The table top (its top face at z = 0, as the coordinates require) and, if the surface
    has legs, four legs down to the floor at z = -height."""
    s = scene.surface
    rgb = hex_to_rgb(s.colour)
    parts = [box((s.width, s.depth, s.thickness), (0, 0, -s.thickness / 2), rgb)]
    if s.legs:
        leg = min(0.06, s.width / 10, s.depth / 10)
        length = s.height - s.thickness
        for sx in (-1, 1):
            for sy in (-1, 1):
                centre = (sx * (s.width / 2 - leg), sy * (s.depth / 2 - leg), -s.thickness - length / 2)
                parts.append(box((leg, leg, length), centre, _shade(rgb, 0.75)))
    return _join(parts)


# --- GLB cache -------------------------------------------------------------------------------


def default_cache_dir() -> Path:
    """`$TIDYSIM_MESH_CACHE`, else `$XDG_CACHE_HOME/tidysim/meshes`, else `~/.cache/tidysim/meshes`.
    Independent of server settings: meshes depend only on the scene files."""
    if os.environ.get("TIDYSIM_MESH_CACHE"):
        return Path(os.environ["TIDYSIM_MESH_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "tidysim" / "meshes"


def mesh_key(obj: SceneObject, base_dir: Path | None = None) -> str:
    """Content hash of everything that shapes the mesh (not the id, label or name)."""
    recipe: dict[str, object] = {"v": MESH_VERSION, "size": list(obj.size), "colour": obj.colour.lower()}
    if obj.mesh.builder is not None:
        recipe["builder"] = obj.mesh.builder
    else:
        recipe["file_sha256"] = hashlib.sha256(resolve_mesh_file(obj, base_dir).read_bytes()).hexdigest()
    return hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()[:24]


def _write_glb(mesh: trimesh.Trimesh, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    glb = mesh.export(file_type="glb")  # bytes for a binary format (typed as any export's result)
    if not isinstance(glb, bytes):
        raise TypeError(f"trimesh exported a {type(glb).__name__} as GLB")
    tmp.write_bytes(glb)
    os.replace(tmp, path)  # atomic: concurrent builders never see half a file


def mesh_glb_path(obj: SceneObject, cache_dir: str | Path | None = None, base_dir: Path | None = None) -> Path:
    """Path of the object's GLB, built on first use: `<cache_dir>/<content hash>.glb`."""
    path = Path(cache_dir or default_cache_dir()) / f"{mesh_key(obj, base_dir)}.glb"
    if not path.exists():
        _write_glb(build_mesh(obj, base_dir), path)
    return path


def surface_glb_path(scene: Scene, cache_dir: str | Path | None = None) -> Path:
    recipe = json.dumps({"v": MESH_VERSION, "surface": scene.surface.model_dump(mode="json")}, sort_keys=True)
    path = Path(cache_dir or default_cache_dir()) / f"surface-{hashlib.sha256(recipe.encode()).hexdigest()[:24]}.glb"
    if not path.exists():
        _write_glb(surface_mesh(scene), path)
    return path
