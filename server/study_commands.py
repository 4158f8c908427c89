"""`tidysim studies [list|create|show|update|close]`: studies from the command line.

The options build the same request bodies as `POST /api/studies` and `PATCH /api/studies/{s}`
(server/schemas.py `StudyIn`, `StudyPatch`) and go through the same crud functions, so the CLI
and the REST API validate alike. `--from study.yaml` is that body written as YAML.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError
from sqlalchemy.engine import make_url

from server import crud
from server.cli import CliError, _session, _settings
from server.schemas import StudyIn, StudyOut, StudyPatch

# option -> body field, for the options both `create` and `update` take
TEXT_OPTIONS = {"title": "title", "completion_code": "completion_code", "redirect_url": "redirect_url"}
FILE_OPTIONS = {"consent": "consent_text", "instructions": "instructions"}


def _read_text(path: str, option: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise CliError(f"--{option} {path}: cannot read file: {exc.strerror or exc}") from None


def _read_study_file(path: str) -> dict[str, Any]:
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise CliError(f"--from {path}: cannot read file: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise CliError(f"--from {path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise CliError(f"--from {path}: expected a mapping of study fields (as the body of POST /api/studies)")
    return data


def _given_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The body fields the command line sets (options left out are not sent)."""
    fields: dict[str, Any] = {}
    if args.scenes is not None:
        fields["scenes"] = [s.strip() for s in args.scenes.split(",") if s.strip()]
    for option, name in TEXT_OPTIONS.items():
        if getattr(args, option) is not None:
            fields[name] = getattr(args, option)
    for option, name in FILE_OPTIONS.items():
        if getattr(args, option) is not None:
            fields[name] = _read_text(getattr(args, option), option)
    if args.ask_for_computer is not None:
        fields["ask_for_computer"] = args.ask_for_computer
    return fields


def _validated(schema: type[BaseModel], fields: dict[str, Any]) -> Any:
    try:
        return schema.model_validate(fields)
    except ValidationError as exc:
        lines = [f"  {'.'.join(str(p) for p in e['loc']) or '(body)'}: {e['msg']}" for e in exc.errors()]
        raise CliError("invalid study:\n" + "\n".join(lines)) from None


def _print_study(out: StudyOut, as_json: bool) -> None:
    if as_json:
        print(out.model_dump_json(indent=1))
        return
    print(f"{out.name}: {out.title or '(no title)'}")
    print(f"  status:          {out.status}, {out.participants} participant(s), created {out.created_at:%Y-%m-%d %H:%M} UTC")
    print(f"  scenes:          {len(out.scenes)}: {', '.join(out.scenes)}")
    print(f"  completion code: {out.completion_code or '-'}")
    print(f"  redirect URL:    {out.redirect_url or '-'}")
    devices = "computers only (phones and tablets are asked to come back on a computer)" if out.ask_for_computer else "any"
    print(f"  devices:         {devices}")
    print(f"  consent text:    {len(out.consent_text)} characters; instructions: {len(out.instructions)} characters")


def _existing_session(args: argparse.Namespace):
    """A session on a database that is already there: listing or changing studies in a folder
    without one must say so, not create an empty SQLite file and list nothing."""

    url = _settings(args).database_url
    database = make_url(url).database if url.startswith("sqlite") else None
    if database and database != ":memory:" and not Path(database).exists():
        raise CliError(
            f"no database at {Path(database).resolve()}: run this where `tidysim serve` keeps its "
            "database, or set TIDYSIM_DATABASE_URL (`tidysim db upgrade` creates an empty one)"
        )
    return _session(args)


def cmd_list(args: argparse.Namespace) -> int:
    with _existing_session(args) as session:
        for study in crud.list_studies(session):
            scenes = ", ".join(s.scene_id for s in study.scenes)
            print(f"{study.name:20} {study.status:7} {crud.participant_count(session, study):5} participants  [{scenes}]")
    return 0


def cmd_create(args: argparse.Namespace) -> int:
    from server.api.research import study_out

    fields = _read_study_file(args.from_file) if args.from_file else {}
    fields.update(_given_fields(args))
    if args.name:
        fields["name"] = args.name
    body = _validated(StudyIn, fields)
    settings = _settings(args)
    with _session(args) as session:
        study = crud.create_study(session, body)
        crud.audit(session, "cli", "create_study", study.name)
        out = study_out(session, study)
    _print_study(out, args.json)
    print(f"participant link: {settings.api_base_url}/study/{out.name}", file=sys.stderr)
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from server.api.research import study_out

    with _existing_session(args) as session:
        out = study_out(session, crud.get_study(session, args.name))
    _print_study(out, args.json)
    return 0


def _update(args: argparse.Namespace, fields: dict[str, Any]) -> int:
    from server.api.research import study_out

    if not fields:
        raise CliError("nothing to change: give at least one option (see `tidysim studies update --help`)")
    patch = _validated(StudyPatch, fields)
    with _existing_session(args) as session:
        study = crud.update_study(session, crud.get_study(session, args.name), patch)
        crud.audit(session, "cli", "update_study", f"{args.name}: {sorted(fields)}")
        out = study_out(session, study)
    _print_study(out, args.json)
    return 0


def cmd_update(args: argparse.Namespace) -> int:
    fields = _given_fields(args)
    if args.status is not None:
        fields["status"] = args.status
    for name in ("completion_code", "redirect_url"):
        if getattr(args, f"clear_{name}"):
            fields[name] = None
    return _update(args, fields)


def cmd_close(args: argparse.Namespace) -> int:
    return _update(args, {"status": "closed"})


def _study_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenes", help="comma-separated scene ids from the catalogue (`tidysim scenes list`), in order")
    parser.add_argument("--title", help="shown to participants")
    parser.add_argument("--consent", metavar="FILE", help="file with the consent text shown before enrolment")
    parser.add_argument("--instructions", metavar="FILE", help="file with the instructions shown above every scene")
    parser.add_argument("--completion-code", help="shown when a participant finishes (e.g. Prolific's code)")
    parser.add_argument("--redirect-url", help="where a finished participant is sent (e.g. Prolific's completion URL)")
    parser.add_argument(
        "--ask-for-computer",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="ask participants on a phone or tablet, before the consent, to come back on a desktop "
        "or laptop computer with a mouse (default: off)",
    )
    parser.add_argument("--json", action="store_true", help="print the study as the REST API returns it")


def register(subparsers: argparse._SubParsersAction) -> None:
    studies = subparsers.add_parser("studies", help="list, create, show, update and close studies")
    studies.set_defaults(func=cmd_list)  # `tidysim studies` alone lists them
    sub = studies.add_subparsers(dest="studies_command", metavar="SUBCOMMAND")
    sub.add_parser("list", help="studies and participant counts").set_defaults(func=cmd_list)

    create = sub.add_parser("create", help="create a study (validated as POST /api/studies)")
    create.add_argument("name", nargs="?", help="study name, a slug used in the study link (or `name:` in --from)")
    create.add_argument(
        "--from",
        dest="from_file",
        metavar="FILE",
        help="YAML with the fields of POST /api/studies; options given as well override it",
    )
    _study_options(create)
    create.set_defaults(func=cmd_create)

    show = sub.add_parser("show", help="a study's settings, scenes and participant count")
    show.add_argument("name")
    show.add_argument("--json", action="store_true", help="print the study as the REST API returns it")
    show.set_defaults(func=cmd_show)

    update = sub.add_parser("update", help="change a study (validated as PATCH /api/studies/{study})")
    update.add_argument("name")
    _study_options(update)
    update.add_argument("--status", choices=["open", "closed"], help="open or close the study to new participants")
    update.add_argument("--clear-completion-code", action="store_true", help="remove the completion code")
    update.add_argument("--clear-redirect-url", action="store_true", help="remove the redirect URL")
    update.set_defaults(func=cmd_update)

    close = sub.add_parser("close", help="close a study to new participants (those enrolled can finish)")
    close.add_argument("name")
    close.add_argument("--json", action="store_true", help="print the study as the REST API returns it")
    close.set_defaults(func=cmd_close)
