"""`tidysim simulate` (the `scenes` commands are in server/scene_commands.py).

`simulate` enrols simulated participants through the participant REST API (docs/rest-api.md),
exactly as a browser does, with the API's one client (server/client.py): against a running server
(`--url`) or, by default, in-process (the app's ASGI interface) on the configured database.
Heavy imports stay inside the command functions so `tidysim --help` stays fast.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from server import crud
from server.client import ApiRejected, ApiUnavailable, Client
from server.config import Settings, get_settings
from server.datasets import dump_json, export_study
from server.db import ensure_schema, session_scope
from sim_scenes.catalog import PAPER_SCENES
from sim_scenes.schema import Scene
from sim_scenes.simulated import draft_steps, external_id, save_truth, simulate_dataset
from sim_scenes.truth import default_sidecar_path, study_sidecar_path

if TYPE_CHECKING:
    from sim_scenes.dataset import Arrangement, Placement
    from sim_scenes.simulated import Simulation


T = TypeVar("T")


class SimulateError(RuntimeError):
    """A problem to report to the user without a traceback."""


# --- simulate ---------------------------------------------------------------------------------


def _check(call: Callable[[], T], what: str) -> T:
    """`call()`, its API errors as SimulateError naming `what`."""
    try:
        return call()
    except ApiRejected as error:
        raise SimulateError(f"{what}: HTTP {error.status}: {str(error.detail)[:300]}") from None
    except ApiUnavailable as error:
        raise SimulateError(f"{what}: the API is unavailable ({error})") from None


def _enrol(client: Client, study: str, external: str, key: str | None) -> dict[str, Any]:
    # Only a researcher key may mark participants simulated; an id already enrolled is a 409.
    enrolling = client.with_token(key)
    for _ in range(20):
        try:
            return enrolling.enrol(study, external, simulated=True)
        except ApiRejected as error:
            if error.status == 409 and "already enrolled" in str(error.detail):
                raise SimulateError(f"{external} has already taken part in study {study!r}: simulate into a new study")
            if error.status != 429:
                raise SimulateError(f"enrol {external}: HTTP {error.status}: {str(error.detail)[:300]}") from None
            # the server limits enrolments per address: wait as long as it asks, then retry
            time.sleep(error.retry_after or 5.0)
        except ApiUnavailable as error:
            raise SimulateError(f"enrol {external}: the API is unavailable ({error})") from None
    raise SimulateError(f"enrol {external}: still rate-limited after 20 attempts")


def study_scenes_via_api(client: Client, token: str) -> list[Scene]:
    """The study's scenes, in order, as the participant API serves them to `token`."""

    participant = client.with_token(token)
    me = _check(participant.me, "participant progress")
    scenes = []
    for item in me["scenes"]:
        got = _check(lambda: participant.scene(item["scene"]), f"scene {item['scene']}")
        scenes.append(Scene.model_validate(got["scene"]))
    return scenes


def _placements_json(placements: list[Placement]) -> list[dict[str, Any]]:
    return [p.model_dump(mode="json") for p in placements]


def push_participant(
    client: Client, study: str, external: str, arrangements: list[Arrangement], token: str | None = None, key: str | None = None
) -> str:
    """Enrol one simulated participant, autosave drafts and submit every scene, finish.
    Returns the server's participant id."""

    if token is None:
        token = _enrol(client, study, external, key)["token"]
    participant = client.with_token(token)
    me = _check(participant.me, f"{external}: progress")
    participant_id = me["participant_id"]
    if me["state"] != "started" or any(s["state"] == "submitted" for s in me["scenes"]):
        raise SimulateError(f"{external} has already taken part in study {study!r}: simulate into a new study")
    for arrangement in arrangements:
        scene = arrangement.scene
        served = _check(participant.next_scene, f"{external}: next scene")
        served_id = (served.get("scene") or {}).get("id")
        if served_id != scene:
            raise SimulateError(f"{external}: server offered scene {served_id!r}, expected {scene!r}")
        seq = 0
        for draft in draft_steps(arrangement.placements):
            seq += 1
            _check(lambda: participant.save_draft(scene, seq, _placements_json(draft)), f"{external}: draft {scene}")
        final = _placements_json(arrangement.placements)
        _check(lambda: participant.submit(scene, seq + 1, final), f"{external}: submit {scene}")
    _check(participant.finish, f"{external}: finish")
    return participant_id


def simulate_via_api(client: Client, study: str, n: int, seed: int, progress: bool = False, key: str | None = None) -> Simulation:
    """Simulate `n` participants of an existing study through the participant API, enrolled
    with the researcher `key` of the study. The scenes are the ones the server's study holds.
    Returns the Simulation with the server's participant ids."""

    if n < 1:
        raise SimulateError("--participants must be at least 1")
    first = _enrol(client, study, external_id(0), key)
    scenes = study_scenes_via_api(client, first["token"])
    dataset, truth = simulate_dataset(study, [s.id for s in scenes], n, seed, scenes={s.id: s for s in scenes})
    truth.participant_ids = {}
    for i, participant in enumerate(dataset.participants):
        external = external_id(i)  # participant i's id and external id in simulate_dataset; the one enrolled first
        token = first["token"] if i == 0 else None
        truth.participant_ids[external] = push_participant(client, study, external, participant.arrangements, token, key)
        if progress and (i + 1) % 25 == 0:
            print(f"  {i + 1}/{n} participants", file=sys.stderr)
    return truth


def _settings(args: argparse.Namespace) -> Settings:
    settings = get_settings()
    if getattr(args, "database_url", None):
        settings = settings.model_copy(update={"database_url": args.database_url})
    return settings


def _ensure_study_in_process(settings: Settings, study: str, scene_ids: list[str], title: str) -> str:
    """Returns a researcher key of this study only, for marking the participants simulated
    (revoke it with _revoke_simulate_key)."""

    ensure_schema(settings)
    with session_scope(settings) as session:
        row = crud.ensure_study(session, study, scene_ids, title=title)
        existing = [s.scene_id for s in row.scenes]
        if existing != scene_ids:
            raise SimulateError(f"study {study!r} already exists with scenes {existing}, not {scene_ids}")
        return crud.create_api_key(session, f"simulate {study}", [study])


def _revoke_simulate_key(settings: Settings, study: str) -> None:
    with session_scope(settings) as session:
        crud.revoke_api_keys(session, f"simulate {study}")


def _ensure_study_remote(client: Client, study: str, scene_ids: list[str], title: str, key: str | None) -> None:
    if not key:
        return  # without a researcher key the study must exist; enrolment says so if it does not
    researcher = client.with_token(key)
    try:
        researcher.study(study)
    except ApiRejected as error:
        if error.status != 404:
            raise SimulateError(f"study {study!r}: HTTP {error.status}: {error.detail}") from None
        _check(lambda: researcher.create_study(study, title, scene_ids), f"create study {study!r}")
    except ApiUnavailable as error:
        raise SimulateError(f"study {study!r}: the API is unavailable ({error})") from None


def cmd_simulate(args: argparse.Namespace) -> int:
    scene_ids = [s.strip() for s in args.scenes.split(",") if s.strip()]
    title = args.title or f"Simulated study {args.study} ({args.participants} participants, seed {args.seed})"
    settings = _settings(args)
    try:
        if args.url:
            key = args.key or os.environ.get("TIDYSIM_RESEARCHER_KEY")
            with Client.connect(args.url) as client:
                _ensure_study_remote(client, args.study, scene_ids, title, key)
                truth = simulate_via_api(client, args.study, args.participants, args.seed, progress=True, key=key)
            where = args.url
        else:
            from server.main import create_app

            key = _ensure_study_in_process(settings, args.study, scene_ids, title)
            # in-process every request comes from one address: lift the per-address enrol limit
            local = settings.model_copy(
                update={"enrol_rate_per_minute": max(settings.enrol_rate_per_minute, 4 * args.participants + 10)}
            )
            try:
                with Client.in_process(create_app(local)) as client:
                    truth = simulate_via_api(client, args.study, args.participants, args.seed, progress=True, key=key)
            finally:
                _revoke_simulate_key(settings, args.study)
            where = "the local database"
        if args.export:
            _export(args, settings, Path(args.export))
    except SimulateError as exc:
        print(f"tidysim simulate: {exc}", file=sys.stderr)
        return 2
    save_truth(truth, truth_path(args, settings))
    print(f"simulated {args.participants} participants (seed {args.seed}) into study {args.study!r} via {where}")
    if args.export:
        print(f"dataset: {args.export}")
    print(f"ground truth: {truth_path(args, settings)}")
    return 0


def truth_path(args: argparse.Namespace, settings: Settings) -> Path:
    """--truth; else next to --export as <name>.truth.json; else <data_dir>/truth/<study>.json."""

    if args.truth:
        return Path(args.truth)
    if args.export:
        return default_sidecar_path(Path(args.export))
    return study_sidecar_path(settings.data_dir, args.study)


def _export(args: argparse.Namespace, settings: Settings, path: Path) -> None:
    """Write the study's dataset as the server exports it (the same bytes as `tidysim export`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if args.url:
        key = args.key or os.environ.get("TIDYSIM_RESEARCHER_KEY")
        if not key:
            raise SimulateError("--export with --url needs a researcher key (--key or TIDYSIM_RESEARCHER_KEY)")
        with Client.connect(args.url, token=key, timeout=60.0) as researcher:
            path.write_bytes(_check(lambda: researcher.export(args.study), f"export {args.study!r}"))
        return

    with session_scope(settings) as session:
        path.write_text(dump_json(export_study(session, args.study)))


# --- registration -----------------------------------------------------------------------------


def register(subparsers: argparse._SubParsersAction) -> None:
    sim = subparsers.add_parser(
        "simulate",
        help="enrol simulated participants through the participant REST API and write their ground truth",
        description="Simulated participants with latent preferences (docs/simulated-participants.md) arrange "
        "the study's scenes through the same REST API a browser uses. Deterministic from --seed.",
    )
    sim.add_argument("--study", required=True, help="study name; created from the catalogue if it does not exist (in-process)")
    sim.add_argument("--participants", type=int, default=75)
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--scenes", default=",".join(PAPER_SCENES), help="comma-separated scene ids for a new study")
    sim.add_argument("--title", default="", help="title for a new study")
    sim.add_argument("--url", help="base URL of a running server (default: in-process on the configured database)")
    sim.add_argument("--key", help="researcher key, to create the study on a remote server (or TIDYSIM_RESEARCHER_KEY)")
    sim.add_argument("--export", metavar="PATH", help="also write the study's dataset (as `tidysim export` does) to PATH")
    sim.add_argument(
        "--truth",
        help="ground-truth sidecar path (default: next to --export as NAME.truth.json, else <data_dir>/truth/<study>.json)",
    )
    sim.set_defaults(func=cmd_simulate)
