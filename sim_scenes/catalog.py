"""The scene catalogue: every `*.yaml` / `*.json` scene file bundled in `sim_scenes/`.

A lab adds a scene by dropping a file here (docs/scenes.md); nothing else needs to change.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import yaml
from pydantic import ValidationError

from sim_scenes.schema import Scene

SCENES_DIR = Path(__file__).resolve().parent
SCENE_SUFFIXES = (".yaml", ".yml", ".json")
PAPER_SCENES = ("abstract_1", "abstract_2", "dining", "office")


class SceneFileError(ValueError):
    """A scene file that cannot be read or does not validate. The message names the file and,
    for validation errors, every offending field as a dotted path (e.g. `objects.2.size`)."""


def display_path(path: Path) -> str:
    """Paths inside the repository are shown relative to it ("sim_scenes/foo.yaml")."""
    try:
        return str(path.resolve().relative_to(SCENES_DIR.parent))
    except ValueError:
        return str(path)


def _format_validation_error(shown: str, error: ValidationError) -> str:
    lines = []
    for item in error.errors():
        field = ".".join(str(part) for part in item["loc"]) or "(top level)"
        lines.append(f"{shown}: {field}: {item['msg']}")
    return "\n".join(lines)


def _read_mapping(path: Path, shown: str) -> object:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SceneFileError(f"{shown}: cannot read file: {exc.strerror or exc}") from exc
    try:
        return json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (yaml.YAMLError, json.JSONDecodeError) as exc:
        raise SceneFileError(f"{shown}: not valid {'JSON' if path.suffix == '.json' else 'YAML'}: {exc}") from exc


def load_scene(path: str | Path) -> Scene:
    """Read and validate one scene file (YAML or JSON). Raises SceneFileError naming the file
    and field, e.g. "sim_scenes/foo.yaml: objects.2.size: Input should be greater than 0"."""
    path = Path(path)
    shown = display_path(path)
    data = _read_mapping(path, shown)
    if not isinstance(data, dict):
        raise SceneFileError(f"{shown}: (top level): expected a mapping of scene fields, got {type(data).__name__}")
    try:
        scene = Scene.model_validate(data)
    except ValidationError as exc:
        raise SceneFileError(_format_validation_error(shown, exc)) from exc
    if scene.id != path.stem:
        # One file per scene, named after it, so `get_scene(id)` and the file agree.
        raise SceneFileError(f"{shown}: id: scene id {scene.id!r} must match the file name {path.stem!r}")
    return scene


def scene_files(directory: str | Path = SCENES_DIR) -> list[Path]:
    return sorted(p for p in Path(directory).iterdir() if p.suffix in SCENE_SUFFIXES and p.is_file())


@lru_cache(maxsize=1)
def catalog() -> dict[str, Scene]:
    """All bundled scenes by id (read once, then cached; call `catalog.cache_clear()` after
    editing files in a long-running process)."""
    scenes: dict[str, Scene] = {}
    for path in scene_files():
        scene = load_scene(path)
        if scene.id in scenes:
            raise SceneFileError(f"{display_path(path)}: id: duplicate scene id {scene.id!r}")
        scenes[scene.id] = scene
    return scenes


def get_scene(scene_id: str) -> Scene:
    try:
        return catalog()[scene_id]
    except KeyError:
        known = ", ".join(sorted(catalog()))
        raise KeyError(f"unknown scene {scene_id!r} (known: {known})") from None
