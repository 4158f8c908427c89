"""The scene catalogue: every `*.yaml` / `*.json` scene file bundled in `sim_scenes/`, plus the
files of any scene folders the caller names (the server passes `TIDYSIM_SCENE_DIRS`).

A lab adds a scene by putting a file in one of its folders (docs/scenes.md); nothing else needs
to change. One id names one scene everywhere (studies, datasets, /predict): the same id from
two sources with different definitions is a conflict, reported for that id only.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path, PurePosixPath, PureWindowsPath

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


def mesh_path_problem(file: str) -> str | None:
    """Why a scene may not name this mesh file (None: it may)."""
    path = PurePosixPath(file)
    if not file.strip() or "\0" in file:
        return "an empty mesh file name"
    if "\\" in file or path.is_absolute() or file.startswith("~") or PureWindowsPath(file).drive:
        return f"mesh file {file!r} is not a relative path: name it relative to the scene's folder"
    if ".." in path.parts:
        return f"mesh file {file!r} leaves the scene's folder ('..'): mesh files stay in the scene's folder or a mesh folder"
    return None


def mesh_problems(scene: Scene, shown: str, base_dir: Path | None = None) -> list[str]:
    """Errors the schema cannot see: unknown mesh builders, mesh file paths a scene may not name
    (absolute, or leaving its folder with `..`) and missing mesh files; each names the object."""
    from sim_scenes.meshes import BUILDERS, resolve_mesh_file  # noqa: PLC0415 trimesh only when checking; sim_scenes.meshes imports this module

    problems = []
    for i, obj in enumerate(scene.objects):
        if obj.mesh.builder is not None and obj.mesh.builder not in BUILDERS:
            problems.append(
                f"{shown}: objects.{i}.mesh.builder: unknown builder {obj.mesh.builder!r} (known: {', '.join(sorted(BUILDERS))})"
            )
        if obj.mesh.file is None:
            continue
        refused = mesh_path_problem(obj.mesh.file)
        if refused is not None:
            problems.append(f"{shown}: objects.{i}.mesh.file: object {obj.id!r}: {refused}")
            continue
        try:
            resolve_mesh_file(obj, base_dir)
        except FileNotFoundError:
            problems.append(f"{shown}: objects.{i}.mesh.file: object {obj.id!r}: no such file {obj.mesh.file!r}")
    return problems


def mesh_file_problems(scene: Scene) -> list[tuple[int, str]]:
    """(object index, why) for each mesh file path the scene may not name: the check of a scene
    that arrives without its folder (a dataset import)."""
    found = []
    for i, obj in enumerate(scene.objects):
        problem = mesh_path_problem(obj.mesh.file) if obj.mesh.file is not None else None
        if problem is not None:
            found.append((i, f"scene {scene.id!r}, object {obj.id!r}: {problem}"))
    return found


def validate_files(paths: Iterable[Path]) -> list[str]:
    """All problems in these scene files, one message per problem (file and field named). One
    id names one scene: a file may not give a bundled scene's id to another definition."""
    problems: list[str] = []
    bundled = catalog()
    for path in paths:
        try:
            scene = load_scene(path)
        except SceneFileError as exc:
            problems.extend(str(exc).splitlines())
            continue
        shown = display_path(path)
        if scene.id in bundled:  # one id, one scene: a bundled id only for the bundled scene itself
            ids = Catalogue()
            ids.add(bundled[scene.id], "bundled")
            ids.add(scene, shown)
            if scene.id in ids.problems:
                problems.append(f"{shown}: id: {ids.problems[scene.id]}")
        problems.extend(mesh_problems(scene, shown, base_dir=path.resolve().parent))
    return problems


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


def same_definition(a: Scene, b: Scene) -> bool:
    """Equal but for `version` (versions are assigned where scenes are stored)."""
    return a.model_dump(mode="json", exclude={"version"}) == b.model_dump(mode="json", exclude={"version"})


@dataclass(frozen=True)
class CatalogueEntry:
    scene: Scene
    source: str  # "bundled", the folder the file is in, or "database"


@dataclass
class Catalogue:
    """Scenes by id with where each comes from; `problems` holds, by scene id (or folder), why
    a scene cannot be used: a conflict between two sources or a file that does not validate."""

    entries: dict[str, CatalogueEntry] = field(default_factory=dict)
    problems: dict[str, str] = field(default_factory=dict)

    def add(self, scene: Scene, source: str) -> None:
        held = self.entries.get(scene.id)
        if scene.id in self.problems or (held is not None and same_definition(held.scene, scene)):
            return
        if held is None:
            self.entries[scene.id] = CatalogueEntry(scene, source)
            return
        del self.entries[scene.id]  # ambiguous: neither definition may be picked silently
        replace = (
            ""
            if held.source == "bundled" or not source.startswith("database")
            else "; or store the folder's file in the database with `tidysim scenes add`"
        )
        self.problems[scene.id] = (
            f"scene id {scene.id!r} has two different definitions ({held.source}; {source}). An id names one "
            f"scene in studies, datasets and predictions: give your scene its own id (the file name and its "
            f"`id`, e.g. 'mylab_{scene.id}'){replace}"
        )

    def merged(self, scenes: Iterable[tuple[Scene, str]]) -> Catalogue:
        out = Catalogue(dict(self.entries), dict(self.problems))
        for scene, source in scenes:
            out.add(scene, source)
        return out

    def get(self, scene_id: str) -> Scene:
        if scene_id in self.problems:
            raise KeyError(self.problems[scene_id])
        try:
            return self.entries[scene_id].scene
        except KeyError:
            raise KeyError(f"scene {scene_id!r} is not in the catalogue (known: {', '.join(sorted(self.entries))})") from None


def load_catalogue(scene_dirs: Sequence[str | Path] = ()) -> Catalogue:
    """The bundled scenes and those of `scene_dirs`. Folders are listed on every call (an edited
    or new file is seen at once, without a restart); each file is parsed once per modification."""
    found = Catalogue()
    for scene in catalog().values():
        found.add(scene, "bundled")
    for folder in map(Path, scene_dirs):
        if not folder.is_dir():
            found.problems[str(folder)] = f"scene folder {folder} does not exist"
            continue
        for path in scene_files(folder):
            try:
                found.add(_load_scene_once(str(path), path.stat().st_mtime_ns), str(folder))
            except SceneFileError as exc:
                found.problems.setdefault(path.stem, str(exc))
    return found


@lru_cache(maxsize=4096)
def _load_scene_once(path: str, mtime_ns: int) -> Scene:
    return load_scene(path)


def get_scene(scene_id: str) -> Scene:
    try:
        return catalog()[scene_id]
    except KeyError:
        known = ", ".join(sorted(catalog()))
        raise KeyError(f"unknown scene {scene_id!r} (known: {known})") from None
