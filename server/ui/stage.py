"""Rendering a scene in a viser client, shared by the participant view (server/ui/app.py) and
any other view of arrangements (e.g. the rating front end): the room, the table, lights,
objects at given poses, and the framing camera. Nothing here edits or saves anything.

    stage = render_arrangement(client, scene, placements)   # read-only picture of an arrangement
    frame_camera(client, scene)                             # whole surface in view
"""

from __future__ import annotations

from dataclasses import dataclass

import viser

from server.ui.geometry import yaw_to_wxyz
from server.ui.look import (
    FLOOR_COLOUR,
    contact_shadow,
    framing_camera,
    object_glb,
    sky_gradient,
    surface_glb,
    wall_tiles,
)
from sim_scenes.schema import Scene

OBJECTS_ROOT = "/objects"
ROUND_SHAPES = ("cylinder", "sphere", "cone")


def add_lights(scene_api: viser.SceneApi) -> None:
    """Sky light plus a warm key light from the front left and a cool rim light from behind.
    Shadows are soft contact shadows (see look.contact_shadow): shadow maps and environment maps
    cost seconds per frame in software WebGL, which many participants' laptops fall back to."""
    scene_api.configure_default_lights(enabled=False, cast_shadow=False)
    scene_api.configure_environment_map(None)
    scene_api.add_light_hemisphere(
        "/sky", sky_color=(255, 251, 242), ground_color=(110, 98, 86), intensity=1.6, wxyz=(0.7071068, 0.7071068, 0.0, 0.0)
    )
    scene_api.add_light_directional("/key", color=(255, 244, 228), intensity=1.9, position=(-0.9, -1.4, 2.6), cast_shadow=False)
    scene_api.add_light_directional("/rim", color=(220, 232, 255), intensity=0.6, position=(1.2, 1.6, 1.5), cast_shadow=False)


def add_room(scene_api: viser.SceneApi, scene: Scene) -> None:
    """Up axis, lights, background, the floor with the table's soft shadow, a tiled wall behind a
    shelf (a surface without legs hangs on a wall), and the table (or shelf) itself."""
    s = scene.surface
    scene_api.set_up_direction("+z")
    scene_api.set_background_image(sky_gradient(), format="png")
    add_lights(scene_api)
    floor_z = -s.height
    scene_api.add_box(
        "/floor",
        color=FLOOR_COLOUR,
        dimensions=(40.0, 40.0, 0.02),
        position=(0.0, 0.0, floor_z - 0.01),
        cast_shadow=False,
        receive_shadow=False,
    )
    if s.legs:
        scene_api.add_image(
            "/floor-shadow",
            contact_shadow(0.22),
            s.width * 1.3,
            s.depth * 1.4,
            position=(0.0, 0.0, floor_z + 0.001),
            cast_shadow=False,
            receive_shadow=False,
        )
    else:
        wall_size = max(2.4, 2.0 * s.width, s.height + 1.0)
        # An image lies in its local xy plane facing +z; turned 90 degrees about x it stands
        # upright facing the participant (-y).
        scene_api.add_image(
            "/wall",
            wall_tiles(wall_size, s.height, s.width),
            wall_size,
            wall_size,
            format="png",
            position=(0.0, s.depth / 2 + 0.004, floor_z + wall_size / 2),
            wxyz=(0.7071068, 0.7071068, 0.0, 0.0),
            cast_shadow=False,
            receive_shadow=False,
        )
    scene_api.add_glb("/surface", surface_glb(scene), cast_shadow=False, receive_shadow=False)


def add_object(scene_api: viser.SceneApi, name: str, scene: Scene, object_id: str, z_offset: float = 0.0) -> viser.GlbHandle:
    """The object's mesh and its contact shadow under the frame `name` (base at z_offset, the
    frame's origin on the surface). Returns the mesh handle (for clicks and drags)."""
    obj = scene.object(object_id)
    mesh = scene_api.add_glb(
        f"{name}/mesh", object_glb(scene, object_id), position=(0.0, 0.0, z_offset), cast_shadow=False, receive_shadow=False
    )
    shadow = contact_shadow(round_=obj.shape in ROUND_SHAPES)
    scene_api.add_image(
        f"{name}/shadow",
        shadow,
        obj.size[0] * 1.3 + 0.02,
        obj.size[1] * 1.3 + 0.02,
        position=(0.0, 0.0, z_offset + 0.0008),
        cast_shadow=False,
        receive_shadow=False,
    )
    return mesh


@dataclass
class Stage:
    """Handles of a read-only arrangement picture: one frame per placed object."""

    frames: dict[str, viser.FrameHandle]


def render_arrangement(client: viser.ClientHandle, scene: Scene, placements: list[dict]) -> Stage:
    """Replace the client's 3D scene by `scene` with the placed objects of `placements`
    (dicts with object, x, y, yaw and optionally placed=False) and frame the camera."""
    scene_api = client.scene
    frames: dict[str, viser.FrameHandle] = {}
    with client.atomic():
        scene_api.reset()
        add_room(scene_api, scene)
        for p in placements:
            if not p.get("placed", True) or p["object"] not in scene.object_ids:
                continue
            name = f"{OBJECTS_ROOT}/{p['object']}"
            frames[p["object"]] = scene_api.add_frame(
                name, show_axes=False, position=(p["x"], p["y"], 0.0), wxyz=yaw_to_wxyz(p["yaw"])
            )
            add_object(scene_api, name, scene, p["object"])
    frame_camera(client, scene)
    return Stage(frames)


def frame_camera(
    client: viser.ClientHandle, scene: Scene, aspect: float | None = None
) -> tuple[float, tuple[float, float, float]]:
    """Point the client's camera so the whole surface fits its canvas (the one it reported, or one
    of `aspect`, width / height); returns (aspect, position)."""
    if aspect is None:
        width, height = client.camera.image_width, client.camera.image_height
        aspect = width / height if width and height else 16 / 9
    position, look_at, fov = framing_camera(scene, aspect)
    with client.atomic():
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.fov = fov
        client.camera.position = tuple(position)
        client.camera.look_at = tuple(look_at)
    return aspect, tuple(position)
