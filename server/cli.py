"""`tidysim` command line. Feature packages add their own subcommands through `register()`."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import threading
from pathlib import Path

from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, IntegrityError

from model import embeddings
from server import crud, datasets, db, hosts
from server import models as m
from server.config import Settings, get_settings
from server.db import SchemaOutOfDate, ensure_schema, session_factory, session_scope
from server.ui import start_ui
from server.workers import WorkerFailed, free_port, serve_workers
from sim_scenes.catalog import PAPER_SCENES
from sim_scenes.dataset import load

FEATURE_COMMANDS = (
    "server.scene_commands",
    "server.study_commands",
    "server.simulate_commands",
    "server.train_commands",
    "server.evaluate_commands",
    "server.model_commands",
    "server.rating_commands",
)


class CliError(Exception):
    """An error for the user: printed without a traceback, exit status 2."""


def _settings(args: argparse.Namespace) -> Settings:
    settings = get_settings()
    if getattr(args, "database_url", None):
        settings = settings.model_copy(update={"database_url": args.database_url})
    return settings


# --- db ---------------------------------------------------------------------------------------


def cmd_db_upgrade(args: argparse.Namespace) -> int:
    settings = _settings(args)
    db.upgrade(settings.database_url, args.revision)
    print(f"database at revision {db.current_revision(settings.database_url)} ({_redact(settings.database_url)})")
    return 0


def cmd_db_downgrade(args: argparse.Namespace) -> int:
    settings = _settings(args)
    db.downgrade(settings.database_url, args.revision)
    print(f"database at revision {db.current_revision(settings.database_url) or 'empty'}")
    return 0


def cmd_db_current(args: argparse.Namespace) -> int:
    settings = _settings(args)
    current, head = db.current_revision(settings.database_url), db.head_revision()
    print(f"current: {current or 'empty'}  head: {head}" + ("" if current == head else "  (run `tidysim db upgrade`)"))
    return 0


def _redact(url: str) -> str:
    return make_url(url).render_as_string(hide_password=True)


# --- admin ------------------------------------------------------------------------------------


def _session(args: argparse.Namespace):
    settings = _settings(args)
    ensure_schema(settings)
    return session_scope(settings)


def cmd_create_key(args: argparse.Namespace) -> int:
    with _session(args) as session:
        secret = crud.create_api_key(session, args.name, args.study)
        crud.audit(
            session, "cli", "create_key", args.name + (f" (studies: {', '.join(args.study)})" if args.study else " (admin)")
        )
        unknown = sorted(set(args.study or ()) - {s.name for s in crud.list_studies(session)})
    print(secret)
    reach = f"reaches only the studies {', '.join(sorted(set(args.study)))}" if args.study else "is an admin key (every study)"
    print(
        f"researcher key {args.name!r} created; it {reach} and is shown only now. Use: Authorization: Bearer <key>",
        file=sys.stderr,
    )
    if unknown:
        print(f"note: no study named {', '.join(unknown)} yet; the key may create it", file=sys.stderr)
    return 0


def cmd_revoke_key(args: argparse.Namespace) -> int:
    with _session(args) as session:
        count = crud.revoke_api_keys(session, args.name)
        crud.audit(session, "cli", "revoke_key", args.name)
    if not count:
        raise CliError(f"no active researcher key named {args.name!r}")
    print(f"revoked {count} key(s) named {args.name!r}")
    return 0


def cmd_list_keys(args: argparse.Namespace) -> int:
    with _session(args) as session:
        rows = crud.list_api_keys(session)
        print(f"{'id':>4}  {'name':30}  {'reaches':30}  {'created (UTC)':16}  {'last used (UTC)':16}  revoked (UTC)")
        for row in rows:
            reach = "every study (admin)" if row.studies is None else ", ".join(row.studies)
            revoked = f"{row.revoked_at:%Y-%m-%d %H:%M}" if row.revoked_at else "-"
            used = f"{row.last_used_at:%Y-%m-%d %H:%M}" if row.last_used_at else "never"
            print(f"{row.id:>4}  {row.name[:30]:30}  {reach[:30]:30}  {row.created_at:%Y-%m-%d %H:%M}  {used:16}  {revoked}")
    return 0


def cmd_resume_link(args: argparse.Namespace) -> int:
    from server.api.research import resume_url

    with _session(args) as session:
        participant = crud.get_participant(session, crud.get_study(session, args.study), args.participant_id)
        ticket, expires_at = crud.resume_ticket(session, participant)
        crud.audit(session, "cli", "resume_link", f"{args.study}/{args.participant_id}")
    print(resume_url(_settings(args).api_base_url, args.study, ticket))
    print(
        f"one-time link, valid until {expires_at:%Y-%m-%d %H:%M} UTC: send it to participant {args.participant_id} only",
        file=sys.stderr,
    )
    return 0


# --- export, import --------------------------------------------------------------------


def cmd_export(args: argparse.Namespace) -> int:
    selected = [p for p in (part.strip() for part in args.participants.split(",")) if p] if args.participants else None
    with _session(args) as session:
        dataset = datasets.export_study(
            session, args.study, participants=selected, state=args.state, include_tests=args.include_tests
        )
        selection = selected is not None or args.state is not None
        what = f"{args.study}: {len(dataset.participants)} selected participants" if selection else args.study
        crud.audit(session, "cli", f"export_{args.format}", what + (" (test runs included)" if args.include_tests else ""))
    text = datasets.to_csv(dataset) if args.format == "csv" else datasets.dump_json(dataset)
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {len(dataset.participants)} participants to {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    try:
        dataset = load(args.file)
    except FileNotFoundError:
        raise CliError(f"{args.file}: no such file") from None
    except ValidationError as exc:
        raise CliError(f"{args.file}: not a valid TidySim dataset:\n{exc}") from None

    settings = _settings(args)
    ensure_schema(settings)
    with session_factory(settings)() as session:
        result = datasets.import_in_batches(session, dataset, args.study, actor="cli")
    print(f"imported {result.participants} participants, {result.arrangements} arrangements into study {result.study!r}")
    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    return 0


# --- serve ------------------------------------------------------------------------------------


def _discard_interrupted_imports(settings: Settings) -> None:
    with session_factory(settings)() as session:
        if removed := datasets.discard_interrupted_imports(session):
            print(f"removed {removed} interrupted import(s)", file=sys.stderr)


def ensure_demo_study(settings: Settings) -> str | None:
    """The embedded default comes ready to use: a demo study with the paper's four scenes, and
    a researcher key printed once when it is first created."""

    with session_scope(settings) as session:
        crud.ensure_study(
            session,
            settings.demo_study,
            list(PAPER_SCENES),
            title="Tidy up: how do you like things arranged?",
            consent_text=DEMO_CONSENT,
            instructions="Arrange each scene the way you find tidiest. There are no right answers.",
            completion_code="TIDYDEMO",
        )
        if session.scalar(select(m.ApiKey.id).limit(1)) is None:
            return crud.create_api_key(session, "default")
    return None


DEMO_CONSENT = (
    "This study records how you arrange objects in a few 3D scenes (about 5 minutes). We store the "
    "positions you choose and, if given, your participant id; nothing else. You may stop at any time."
)


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.main import serving_app

    settings = _settings(args)
    options = {
        "host": args.host,
        "api_port": args.port,
        "ui_port": args.ui_port,
        "workers": args.workers,
        "ui_workers": args.ui_workers,
    }
    settings = settings.model_copy(update={k: v for k, v in options.items() if v})
    ensure_schema(settings)
    _register_host(settings)
    _discard_interrupted_imports(settings)
    new_key = ensure_demo_study(settings)
    # Several 3D-app processes: the parent only supervises, the REST API runs in workers too.
    ui_processes = settings.ui_workers if settings.ui_workers > 1 else 0
    app = serving_app(settings) if settings.workers == 1 and not ui_processes else None
    ui = None if ui_processes else _start_ui(settings)
    ui_port = ui.get_port() if ui else settings.ui_port or free_port(settings.host)
    base = settings.api_base_url
    print(f"TidySim study server ({_redact(settings.database_url)})")
    print(f"  dashboard:         {base}/dashboard   (sign in with a researcher key)")
    print(f"  participant link:  {base}/study/{settings.demo_study}   (pattern: {base}/study/<study>?PROLIFIC_PID=<id>)")
    print(f"  3D simulator:      http://{settings.host}:{ui_port}")
    print(f"  researcher API:    {base}/docs   (export: {base}/api/studies/<study>/export)")
    if app is None:
        print(f"  API processes:     {settings.workers}")
    if ui_processes:
        print(f"  3D app processes:  {ui_processes}")
    print(f"  host:              {settings.host_id}")
    if new_key:
        print(f"  researcher key:    {new_key}   (shown once; create more with `tidysim admin create-key NAME`)")
    sys.stdout.flush()
    try:
        if app is not None:
            from server.timeouts import uvicorn_options

            uvicorn.run(app, host=settings.host, port=settings.api_port, log_level="warning", **uvicorn_options(settings))
        else:
            # Workers are new processes that build their app from the environment: hand on what
            # the command line set, and the 3D app's real port for the links they give out.
            os.environ.update(worker_environment(settings, ui_port))
            serve_workers(settings.host, settings.api_port, settings.workers, ui_port=ui_port, ui_count=ui_processes)
    finally:
        if ui is not None:
            ui.stop()
    return 0


def _worker_count(text: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 64:
        raise argparse.ArgumentTypeError(f"expected a number of processes from 1 to 64, got {text!r}")
    return int(text)


def worker_environment(settings: Settings, ui_port: int) -> dict[str, str]:
    return {
        "TIDYSIM_DATABASE_URL": settings.database_url,
        "TIDYSIM_HOST": settings.host,
        "TIDYSIM_API_PORT": str(settings.api_port),
        "TIDYSIM_UI_PORT": str(ui_port),
        "TIDYSIM_HOST_ID": settings.host_id,
    }


def _register_host(settings: Settings) -> None:
    try:
        hosts.register(settings)
    except hosts.SingleHostOnly as exc:
        raise CliError(str(exc)) from None
    hosts.start_heartbeat(settings, threading.Event())


def cmd_hosts(args: argparse.Namespace) -> int:
    for host in hosts.live_hosts(_settings(args)):
        print(
            f"{host.host_id:24} {host.api_url:32} started {host.started_at:%Y-%m-%d %H:%M:%S} UTC, "
            f"last heartbeat {host.last_seen:%H:%M:%S}"
        )
    return 0


def _start_ui(settings: Settings):
    return start_ui(settings, settings.api_base_url)


# --- parser -----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tidysim", description="TidySim: tidying-preference studies and NeatNet.")
    parser.add_argument("--database-url", help="override TIDYSIM_DATABASE_URL")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    serve = sub.add_parser("serve", help="run the study server (REST API + 3D simulator)")
    serve.add_argument("--host")
    serve.add_argument("--port", type=int, help="REST API port (default 8000)")
    serve.add_argument("--ui-port", type=int, help="3D simulator port (default 8080)")
    serve.add_argument("--workers", type=_worker_count, help="REST API processes (default 1; see docs/running-a-study.md)")
    serve.add_argument(
        "--ui-workers", type=_worker_count, help="3D simulator processes on the UI port (default 1; see docs/running-a-study.md)"
    )
    serve.set_defaults(func=cmd_serve)

    db = sub.add_parser("db", help="database schema").add_subparsers(dest="db_command", required=True)
    up = db.add_parser("upgrade", help="migrate to the newest schema (or --revision)")
    up.add_argument("--revision", default="head")
    up.set_defaults(func=cmd_db_upgrade)
    down = db.add_parser("downgrade", help="migrate back (default: to empty)")
    down.add_argument("--revision", default="base")
    down.set_defaults(func=cmd_db_downgrade)
    db.add_parser("current", help="show the schema revision").set_defaults(func=cmd_db_current)

    admin = sub.add_parser("admin", help="researcher keys").add_subparsers(dest="admin_command", required=True)
    create = admin.add_parser("create-key", help="create a researcher API key (printed once)")
    create.add_argument("name")
    create.add_argument(
        "--study",
        action="append",
        metavar="S",
        help="limit the key to this study (repeatable); without it: an admin key, every study",
    )
    create.set_defaults(func=cmd_create_key)
    revoke = admin.add_parser("revoke-key", help="revoke every key with this name")
    revoke.add_argument("name")
    revoke.set_defaults(func=cmd_revoke_key)
    admin.add_parser(
        "list-keys", help="every researcher key: id, name, the studies it reaches, created, last used, revoked"
    ).set_defaults(func=cmd_list_keys)
    sub.add_parser("hosts", help="hosts serving this database (heartbeat in the last 90 s)").set_defaults(func=cmd_hosts)
    resume = admin.add_parser("resume-link", help="a one-time link that resumes a participant on another device")
    resume.add_argument("study")
    resume.add_argument("participant_id", help="the participant's id (as in the export, p_...)")
    resume.set_defaults(func=cmd_resume_link)

    export = sub.add_parser("export", help="export a study's dataset")
    export.add_argument("--study", required=True)
    export.add_argument("--format", choices=["json", "csv"], default="json")
    export.add_argument("--out", "-o", help="file to write (default: standard output)")
    export.add_argument("--participants", metavar="ID,ID", help="only these participants (ids as in the export, p_...)")
    export.add_argument("--state", choices=["started", "finished", "abandoned"], help="only participants in this state")
    export.add_argument("--include-tests", action="store_true", help="also researchers' test runs (Try the study)")
    export.set_defaults(func=cmd_export)

    imp = sub.add_parser("import", help="load a dataset JSON file into a new study")
    imp.add_argument("file")
    imp.add_argument("--study", help="study name (default: the name in the file)")
    imp.set_defaults(func=cmd_import)

    for module_name in FEATURE_COMMANDS:
        importlib.import_module(module_name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)

    settings = get_settings()
    embeddings.configure(settings.embeddings, Path(settings.data_dir) / "embeddings")
    try:
        return int(args.func(args) or 0)
    except (CliError, SchemaOutOfDate, WorkerFailed, crud.NotFound, crud.Conflict, crud.InvalidInput) as exc:
        print(f"tidysim: error: {exc}", file=sys.stderr)
        return 2
    except DBAPIError as exc:  # never the driver's text: it carries the statement's parameters
        print(f"tidysim: error: {database_error_message(exc)}", file=sys.stderr)
        return 2


def database_error_message(exc: DBAPIError) -> str:
    from server.errors import INTEGRITY_CONFLICT

    if isinstance(exc, IntegrityError):
        return INTEGRITY_CONFLICT
    return f"the database refused or could not be reached ({type(exc.orig).__name__}); check --database-url and retry"


if __name__ == "__main__":
    sys.exit(main())
