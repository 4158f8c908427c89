"""What the 3D view looks like: meshes (cached as GLB bytes), the table, the floor, lights and
a camera that frames the whole surface for the participant's window."""

from __future__ import annotations

import io
import json
import logging
import math
import struct
import threading
from functools import lru_cache

import numpy as np
import trimesh

from sim_scenes.meshes import build_mesh, surface_mesh
from sim_scenes.schema import Scene, SceneObject, hex_to_rgb

log = logging.getLogger(__name__)

FLOOR_COLOUR = (166, 156, 145)  # darker than every bundled table top, so the table stands out
WALL_COLOUR = (236, 238, 235)
OVERLAP_COLOUR = (225, 45, 45)
SELECTION_COLOUR = (40, 120, 255)
SKY_TOP, SKY_BOTTOM = (233, 238, 242), (206, 200, 192)  # background gradient behind the room

_glb_lock = threading.Lock()


def _rgba(colour: str) -> list[int]:
    return [int(round(c * 255)) for c in hex_to_rgb(colour)] + [255]


def _fallback_object_mesh(obj: SceneObject) -> trimesh.Trimesh:
    """A coloured primitive of the object's size, base at z=0 (used when sim_scenes.meshes has no
    recipe for the object)."""
    sx, sy, sz = obj.size
    if obj.shape == "cylinder":
        mesh = trimesh.creation.cylinder(radius=min(sx, sy) / 2, height=sz, sections=32)
    elif obj.shape == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        mesh.apply_scale((sx / 2, sy / 2, sz / 2))
    elif obj.shape == "cone":
        mesh = trimesh.creation.cone(radius=min(sx, sy) / 2, height=sz, sections=32)
        mesh.apply_translation((0, 0, sz / 2))
    else:
        mesh = trimesh.creation.box(extents=(sx, sy, sz))
    mesh.apply_translation((0, 0, sz / 2 - (mesh.bounds[0][2] + mesh.bounds[1][2]) / 2))
    mesh.visual.face_colors = _rgba(obj.colour)
    return mesh


def object_mesh(obj: SceneObject) -> trimesh.Trimesh:
    """The object's recognisable mesh (sim_scenes.meshes); its shape in its size and colour when
    the scene names a builder or file that does not resolve or load (logged): the object can
    still be placed and the scene submitted."""
    try:
        return build_mesh(obj)
    except (KeyError, ValueError, OSError) as exc:
        log.warning("object %r drawn as its shape (%s): %s", obj.id, obj.shape, exc)
        return _fallback_object_mesh(obj)


def _to_glb(mesh: trimesh.Trimesh) -> bytes:
    with io.BytesIO() as buffer:
        mesh.export(buffer, file_type="glb")
        return with_matte_material(buffer.getvalue())


def with_matte_material(glb: bytes) -> bytes:
    """Give every primitive a non-metallic, fairly rough material. trimesh writes vertex-coloured
    meshes without a material, and glTF's default material is fully metallic, which renders
    black under plain lights (only an environment map, costly in software WebGL, would light it)."""
    json_length = struct.unpack_from("<I", glb, 12)[0]
    document = json.loads(glb[20 : 20 + json_length])
    document["materials"] = [
        {
            "name": "matte",
            "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0, "roughnessFactor": 0.7},
        }
    ]
    for mesh in document.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            primitive["material"] = 0
    chunk = json.dumps(document, separators=(",", ":")).encode()
    chunk += b" " * (-len(chunk) % 4)  # chunks are 4-byte aligned, JSON padded with spaces
    rest = glb[20 + json_length :]
    header = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(chunk) + len(rest))
    return header + struct.pack("<I4s", len(chunk), b"JSON") + chunk + rest


@lru_cache(maxsize=512)
def _object_glb_cached(scene_json: str, object_id: str) -> bytes:
    scene = Scene.model_validate_json(scene_json)
    return _to_glb(object_mesh(scene.object(object_id)))


@lru_cache(maxsize=64)
def _surface_glb_cached(scene_json: str) -> bytes:
    return _to_glb(surface_mesh(Scene.model_validate_json(scene_json)))


def object_glb(scene: Scene, object_id: str) -> bytes:
    """GLB bytes of an object, built once per scene version and shared by all participants."""
    with _glb_lock:
        return _object_glb_cached(scene.model_dump_json(), object_id)


def surface_glb(scene: Scene) -> bytes:
    with _glb_lock:
        return _surface_glb_cached(scene.model_dump_json())


def _superellipse_distance(resolution: int, power: float = 4.0) -> np.ndarray:
    """0 at the centre, 1 at the edge midpoints of a rounded square (power 4) or a circle
    (power 2) filling the image."""
    u = np.linspace(-1.0, 1.0, resolution)
    grid_u, grid_v = np.meshgrid(u, u)
    return (np.abs(grid_u) ** power + np.abs(grid_v) ** power) ** (1 / power)


def _rgba_image(rgb: tuple[int, int, int], alpha: np.ndarray) -> np.ndarray:
    image = np.zeros((*alpha.shape, 4), dtype=np.uint8)
    image[..., :3] = rgb
    image[..., 3] = np.round(np.clip(alpha, 0.0, 1.0) * 255).astype(np.uint8)
    return image


@lru_cache(maxsize=8)
def contact_shadow(strength: float = 0.42, round_: bool = False, resolution: int = 64) -> np.ndarray:
    """RGBA image of a soft shadow blob (a rounded square, or a disc under round objects,
    fading out), laid flat under objects and the table. Stretched to each footprint, it grounds
    objects visually at no render cost."""
    distance = _superellipse_distance(resolution, 2.0 if round_ else 4.0)
    return _rgba_image((40, 32, 26), np.clip((1.0 - distance) / 0.45, 0.0, 1.0) ** 1.6 * strength)


@lru_cache(maxsize=4)
def footprint_marker(rgb: tuple[int, int, int], fill: float, resolution: int = 96) -> np.ndarray:
    """RGBA image of a rounded outline (with an optional translucent fill) to lay under an
    object: blue for the selected object, red for overlapping ones."""
    distance = _superellipse_distance(resolution)
    ring = np.clip(1.0 - np.abs(distance - 0.9) / 0.07, 0.0, 1.0)
    inside = (distance < 0.9).astype(float) * fill
    return _rgba_image(rgb, np.maximum(ring * 0.95, inside))


@lru_cache(maxsize=8)
def wall_tiles(size: float, shelf_z: float, shelf_width: float, tile: float = 0.15, pixels_per_metre: int = 256) -> np.ndarray:
    """RGB image of a square wall (`size` metres) of tiles with grout lines and the shelf's soft
    shadow baked in just below the shelf (at `shelf_z` metres above the wall's bottom edge).
    Baked, because a separate translucent shadow plane in front of the wall hides the wall."""
    resolution = int(size * pixels_per_metre)
    metres = (np.arange(resolution) + 0.5) / pixels_per_metre
    image = np.empty((resolution, resolution, 3), dtype=float)
    image[...] = WALL_COLOUR
    grout = (metres % tile) < 2.0 / pixels_per_metre
    image[grout, :] = (224, 227, 225)
    image[:, grout] = (224, 227, 225)
    height_above_floor = metres[:, None]  # upright as stage.add_room stands it: row 0 at the floor
    below_shelf = shelf_z - height_above_floor
    vertical = np.where(below_shelf > 0, np.exp(-below_shelf / 0.06), 0.0)
    horizontal = np.clip((shelf_width / 2 + 0.05 - np.abs(metres[None, :] - size / 2)) / 0.08, 0.0, 1.0)
    image *= 1.0 - 0.22 * (vertical * horizontal)[..., None]
    return image.round().astype(np.uint8)


@lru_cache(maxsize=1)
def sky_gradient(height: int = 256) -> np.ndarray:
    """RGB image of a vertical gradient (light at the top), the background behind the room."""
    t = np.linspace(0.0, 1.0, height)[:, None, None]
    column = (1 - t) * np.array(SKY_TOP) + t * np.array(SKY_BOTTOM)
    return np.repeat(column, 4, axis=1).astype(np.uint8)


def surface_word(scene: Scene) -> str:
    """What participants call the surface in the panel texts: shelf, desk or table."""
    words = f"{scene.id} {scene.title}".lower()
    return next((word for word in ("shelf", "desk") if word in words), "table")


def framing_camera(scene: Scene, aspect: float, margin: float = 0.88) -> tuple[np.ndarray, np.ndarray, float]:
    """Camera (position, look_at, vertical fov in radians) looking along the scene's camera
    direction from just far enough that the whole surface (and objects standing on it) fills
    `margin` of the view at the window's aspect ratio (width / height)."""
    look_at = np.array(scene.camera.look_at, dtype=float)
    direction = np.array(scene.camera.position, dtype=float) - look_at
    direction /= np.linalg.norm(direction)
    fov = math.radians(scene.camera.fov_degrees)
    tallest = max(o.size[2] for o in scene.objects)
    hw, hd = scene.surface.width / 2, scene.surface.depth / 2
    points = np.array([[x, y, z] for x in (-hw, hw) for y in (-hd, hd) for z in (0.0, tallest)])
    forward = -direction
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan_v = math.tan(fov / 2) * margin
    tan_h = math.tan(fov / 2) * aspect * margin

    def fits(distance: float) -> bool:
        rel = points - (look_at + direction * distance)
        depth = rel @ forward
        if (depth <= 0.05).any():
            return False
        return bool((np.abs(rel @ right) / depth <= tan_h).all() and (np.abs(rel @ up) / depth <= tan_v).all())

    near, far = 0.1, 20.0
    for _ in range(40):
        middle = (near + far) / 2
        near, far = (near, middle) if fits(middle) else (middle, far)
    return look_at + direction * far, look_at, fov
