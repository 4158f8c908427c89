"""The scene file format: one YAML file per scene in `sim_scenes/`, validated here.

Coordinates (used everywhere in TidySim: scene files, the database, datasets, the model):
the origin is the centre of the surface's top face; +x points to the participant's right,
+y away from the participant, +z up; metres. `yaw` is the rotation about +z in radians,
counter-clockwise seen from above, 0 meaning the object's local axes match the surface's.
"""

from __future__ import annotations

import math
import re
from functools import cached_property
from typing import Annotated, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

SLUG = r"^[a-z0-9][a-z0-9_\-]*$"
Colour = Annotated[str, Field(pattern=r"^#[0-9a-fA-F]{6}$", description="hex RGB, e.g. #ff8800")]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]

Shape = Literal["box", "cylinder", "sphere", "cone", "capsule", "torus", "other"]
SHAPES: tuple[Shape, ...] = get_args(Shape)


class Strict(BaseModel):
    """A record of one of TidySim's file formats (scene, dataset, truth sidecar): an unknown
    field is an error, never silently dropped."""

    model_config = ConfigDict(extra="forbid")


class _Frozen(Strict):
    """A part of a scene definition: immutable once parsed (parsed scenes are cached and shared)."""

    model_config = ConfigDict(frozen=True)


def hex_to_rgb(colour: str) -> tuple[float, float, float]:
    """'#ff8000' -> (1.0, 0.502, 0.0)."""
    red, green, blue = (int(colour[i : i + 2], 16) / 255.0 for i in (1, 3, 5))
    return red, green, blue


class Surface(_Frozen):
    """The table top (or desk, shelf...) that objects are arranged on."""

    width: Positive = Field(description="extent along x, metres")
    depth: Positive = Field(description="extent along y, metres")
    height: Positive = Field(0.75, description="height of the top above the floor, metres")
    thickness: Positive = 0.04
    colour: Colour = "#a47449"
    legs: bool = True

    def contains(self, x: float, y: float) -> bool:
        return abs(x) <= self.width / 2 + 1e-9 and abs(y) <= self.depth / 2 + 1e-9


class Camera(_Frozen):
    """Initial camera; `position` and `look_at` are in scene coordinates (metres)."""

    position: tuple[Finite, Finite, Finite] = (0.0, -1.2, 1.0)
    look_at: tuple[Finite, Finite, Finite] = (0.0, 0.0, 0.0)
    fov_degrees: Annotated[float, Field(gt=5, lt=150)] = 50.0


class Mesh(_Frozen):
    """How an object looks. Exactly one of `builder` (a named trimesh recipe in
    `sim_scenes.meshes`, e.g. "fork", "monitor", "box") or `file` (a mesh file path relative
    to `sim_scenes/`, any format trimesh loads)."""

    builder: str | None = None
    file: str | None = None

    @model_validator(mode="after")
    def _one_source(self) -> Mesh:
        if (self.builder is None) == (self.file is None):
            raise ValueError("give exactly one of 'builder' or 'file'")
        return self


class SceneObject(_Frozen):
    id: Annotated[str, Field(pattern=SLUG, description="unique within the scene; used in placements")]
    name: Annotated[str, Field(min_length=1, description="phrase for word embeddings, e.g. 'coffee mug'")]
    label: str = Field(description="what participants see")
    mesh: Mesh
    size: tuple[Positive, Positive, Positive] = Field(description="footprint x, y and height (m) at yaw 0")
    colour: Colour = "#cccccc"
    shape: Shape = "other"
    in_inventory: bool = Field(True, description="starts in the inventory rather than on the surface")
    start: tuple[Finite, Finite, Finite] | None = Field(
        None, description="x, y, yaw of an object that starts on the surface (in_inventory false)"
    )
    held_out: bool = Field(False, description="target of the 'object unseen in training' experiment: dropped from training data")

    @model_validator(mode="after")
    def _start_matches_inventory(self) -> SceneObject:
        if not self.in_inventory and self.start is None:
            raise ValueError("an object with in_inventory: false needs a 'start' pose [x, y, yaw]")
        return self

    @property
    def footprint_radius(self) -> float:
        """Radius of the circle bounding the footprint (any yaw)."""
        return 0.5 * math.hypot(self.size[0], self.size[1])


class Scene(_Frozen):
    id: Annotated[str, Field(pattern=SLUG)]
    version: Annotated[int, Field(ge=1)] = 1
    title: str
    kind: Literal["abstract", "real"]
    instructions: str = Field(description="shown to participants above the scene")
    surface: Surface
    camera: Camera = Camera()
    objects: Annotated[list[SceneObject], Field(min_length=1, max_length=64)]

    @field_validator("objects")
    @classmethod
    def _unique_ids(cls, objects: list[SceneObject]) -> list[SceneObject]:
        seen: set[str] = set()
        for obj in objects:
            if obj.id in seen:
                raise ValueError(f"duplicate object id {obj.id!r}")
            seen.add(obj.id)
        return objects

    @model_validator(mode="after")
    def _starts_on_surface(self) -> Scene:
        for obj in self.objects:
            if obj.start is not None and not self.surface.contains(obj.start[0], obj.start[1]):
                raise ValueError(f"object {obj.id!r}: start pose lies outside the surface")
        return self

    @cached_property
    def objects_by_id(self) -> dict[str, SceneObject]:
        """Built once per scene (scenes are frozen): object lookups are on the prediction hot path."""
        return {o.id: o for o in self.objects}

    def object(self, object_id: str) -> SceneObject:
        try:
            return self.objects_by_id[object_id]
        except KeyError:
            raise KeyError(object_id) from None

    @property
    def object_ids(self) -> list[str]:
        return list(self.objects_by_id)


FEATURE_NAMES = ("size_x", "size_y", "size_z", "red", "green", "blue") + tuple(f"shape_{s}" for s in SHAPES)


def semantic_features(obj: SceneObject) -> list[float]:
    """Feature vector of an abstract object (the paper: size, RGB colour, shape one-hot),
    laid out as FEATURE_NAMES. Sizes in metres, colours in [0, 1]."""
    one_hot = [1.0 if obj.shape == s else 0.0 for s in SHAPES]
    return [*obj.size, *hex_to_rgb(obj.colour), *one_hot]


def slugify(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")
