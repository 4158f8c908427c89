"""`tidysim scenes list|validate|add`: the scene catalogue (docs/scenes.md).

The catalogue is the bundled scenes, the files in `TIDYSIM_SCENE_DIRS` and the scenes added to
the database with `scenes add` (which every server on that database then has).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from server import crud
from server.cli import CliError, _session, _settings
from sim_scenes.catalog import SCENES_DIR, load_scene, scene_files, validate_files


def cmd_scenes_list(args: argparse.Namespace) -> int:
    with _session(args) as session:
        found = crud.catalogue(session)
    for entry in found.entries.values():
        scene, s = entry.scene, entry.scene.surface
        held = [o.id for o in scene.objects if o.held_out]
        extra = f", held out: {', '.join(held)}" if held else ""
        print(
            f"{scene.id:20} v{scene.version:<3} {scene.kind:8} {len(scene.objects):2} objects  "
            f"{s.width:.2f} x {s.depth:.2f} m  {scene.title}{extra}  [{entry.source}]"
        )
    for problem in found.problems.values():
        print(f"cannot use: {problem}", file=sys.stderr)
    return 1 if found.problems else 0


def cmd_scenes_validate(args: argparse.Namespace) -> int:
    folders = [SCENES_DIR, *_settings(args).scene_dirs]
    paths = [Path(f) for f in args.files] if args.files else [p for d in folders if d.is_dir() for p in scene_files(d)]
    problems = validate_files(paths)
    for problem in problems:
        print(problem, file=sys.stderr)
    bad = {p.split(": ", 1)[0] for p in problems}
    print(f"{len(paths) - len(bad)} of {len(paths)} scene file(s) valid")
    return 1 if problems else 0


def cmd_scenes_add(args: argparse.Namespace) -> int:
    """All files or none: every file is validated before anything is stored, in one transaction."""

    paths = [Path(f) for f in args.files]
    problems = validate_files(paths)
    if problems:
        raise CliError("nothing added:\n" + "\n".join(problems))
    scenes = [load_scene(path) for path in paths]
    twice = sorted({s.id for s in scenes if [t.id for t in scenes].count(s.id) > 1})
    if twice:
        raise CliError(f"nothing added: more than one file defines {', '.join(twice)}")
    with _session(args) as session:
        rows = [crud.add_to_catalogue(session, scene) for scene in scenes]
        crud.audit(session, "cli", "add_scenes", ", ".join(f"{r.scene_id} v{r.version}" for r in rows))
    for path, scene, row in zip(paths, scenes, rows):
        assigned = (
            "" if row.version == scene.version else f" (v{scene.version} of this id is another scene: versions are assigned)"
        )
        print(f"added {row.scene_id} v{row.version} from {path}{assigned}")
        if any(o.mesh.file for o in scene.objects):
            print(
                f"note: {path}: mesh files stay on this host; where they are missing the 3D app draws the object as its `shape`",
                file=sys.stderr,
            )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    scenes = subparsers.add_parser("scenes", help="the scene catalogue: bundled, TIDYSIM_SCENE_DIRS and the database")
    scenes_sub = scenes.add_subparsers(dest="scenes_command", required=True, metavar="SUBCOMMAND")
    listing = scenes_sub.add_parser("list", help="every scene and where it comes from (bundled / folder / database)")
    listing.set_defaults(func=cmd_scenes_list)
    validate = scenes_sub.add_parser("validate", help="validate scene files (default: the bundled ones and TIDYSIM_SCENE_DIRS)")
    validate.add_argument("files", nargs="*", metavar="FILE", help="scene files (YAML or JSON)")
    validate.set_defaults(func=cmd_scenes_validate)
    add = scenes_sub.add_parser("add", help="validate scene files and store them in the database's catalogue")
    add.add_argument("files", nargs="+", metavar="FILE", help="scene files (YAML or JSON)")
    add.set_defaults(func=cmd_scenes_add)
