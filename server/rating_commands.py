"""`tidysim ratings ...`: create a rating round (optionally answered by simulated raters), results."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from model.experiments.data import GroundTruth
from model.methods.base import Pose
from server import crud, ratings
from server.cli import CliError
from server.client import Client
from server.config import get_settings
from server.db import ensure_schema, session_factory, session_scope
from server.hosts import public_base_url
from server.links import rater_link
from server.schemas import RATED_EXPERIMENTS, RatingRoundIn, RatingRoundOut
from sim_scenes.schema import Scene
from sim_scenes.truth import study_sidecar_path

if TYPE_CHECKING:
    from sqlalchemy.orm import Session

    from server import models as m


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("ratings", help="the blinded rating study")
    sub = parser.add_subparsers(dest="ratings_command", required=True)

    create = sub.add_parser("create", help="generate a rating round from a NeatNet version and test participants")
    create.add_argument("--study", required=True)
    create.add_argument("--name", required=True, help="round name, unique within the study")
    create.add_argument("--version", type=int, help="NeatNet model version (default: the active one)")
    create.add_argument("--participants", nargs="+", help="test participant ids (default: the model's test split)")
    create.add_argument("--experiments", nargs="+", choices=RATED_EXPERIMENTS, help="default: all three")
    create.add_argument("--seed", type=int, default=0)
    create.add_argument("--simulate", action="store_true", help="answer as simulated raters (proxy rating of the truth)")
    create.add_argument("--truth", type=Path, help="ground-truth sidecar (default: <data_dir>/truth/<study>.json)")
    create.set_defaults(func=cmd_create)

    res = sub.add_parser("results", help="mean +- sd per method x scene, and NeatNet vs Pose-Graph")
    res.add_argument("--name", required=True)
    res.add_argument("--study", help="the round's study (needed when several studies have a round of that name)")
    res.add_argument("--format", choices=["table", "json", "csv"], default="table")
    res.set_defaults(func=cmd_results)


def cmd_create(args: argparse.Namespace) -> int:
    # Generation (CPU-bound, minutes) runs in a background process at the lowest priority
    # (server/jobs.py): the study server on the same machine keeps its cores.
    settings = get_settings()
    ensure_schema(settings)
    body = RatingRoundIn(
        name=args.name, model_version=args.version, participants=args.participants, experiments=args.experiments, seed=args.seed
    )
    truth = args.truth or study_sidecar_path(settings.data_dir, args.study)
    if args.simulate and not truth.exists():  # before anything is stored
        raise crud.NotFound(f"no ground-truth sidecar at {truth}: only simulated studies can be rated without people")
    with session_factory(settings)() as session:  # create_round keeps its write transaction short
        out = ratings.create_round(session, crud.get_study(session, args.study), body, actor="cli")
    print(f"rating round {out.name!r}: {len(out.raters)} raters, {sum(r.items for r in out.raters)} arrangements")
    if args.simulate:
        simulate_raters(out, truth)
        print(f"simulated raters answered with the proxy rating of {truth}")
    else:
        base = public_base_url(settings)
        for rater in out.raters:
            print(f"  participant {rater.participant_id}: {rater_link(base, rater.token)}")
    return 0


def simulate_raters(round_out: RatingRoundOut, truth_path: Path, client: Client | None = None) -> None:
    """Each simulated rater rates every arrangement by the documented proxy of its error against
    their noise-free ideal, through the same rater API a browser uses (in-process unless a
    `client` of a server is given)."""

    if not truth_path.exists():
        raise crud.NotFound(f"no ground-truth sidecar at {truth_path}: only simulated studies can be rated without people")
    truth = GroundTruth.load(truth_path)
    if client is None:
        from server.main import create_app

        with Client.in_process(create_app(get_settings())) as local:
            return simulate_raters(round_out, truth_path, local)
    for rater_out in round_out.raters:
        rater = client.with_token(rater_out.token)
        for item in rater.items()["items"]:
            scene = Scene.model_validate(item["scene"])
            ideal = truth.ideal(rater_out.participant_id, scene)
            if ideal is None:
                raise crud.NotFound(f"participant {rater_out.participant_id} has no simulated truth")
            errors = [100 * Pose(p["x"], p["y"]).distance(ideal[p["object"]]) for p in item["placements"] if p["object"] in ideal]
            rater.rate(item["item_id"], 1, round(truth.rating(sum(errors) / len(errors)), 2))
        rater.submit_ratings()


def cmd_results(args: argparse.Namespace) -> int:
    ensure_schema(get_settings())
    with session_scope() as session:
        round_ = _round(session, args.name, args.study)
        if args.format == "csv":
            sys.stdout.write(ratings.ratings_csv(session, round_))
            return 0
        result = ratings.results(session, round_)
    if args.format == "json":
        print(json.dumps(result.model_dump(mode="json"), indent=1))
        return 0
    print(markdown_results(result))
    return 0


def _round(session: Session, name: str, study: str | None) -> m.RatingRound:
    """The round named on the command line: within --study, else the one study that has it."""
    if study is not None:
        return ratings.get_round(session, crud.get_study(session, study), name)
    try:
        return ratings.find_round(session, name, lambda _: True)[1]
    except ratings.AmbiguousRound as exc:
        raise CliError(
            f"the studies {', '.join(exc.studies)} each have a rating round named {name!r}: "
            f"give --study, e.g. `tidysim ratings results --name {name} --study {exc.studies[0]}`"
        ) from None


def markdown_results(result) -> str:
    """One table per experiment: rows methods, columns scenes + average (as the paper's tables)."""
    lines = [f"Rating round {result.round}: {result.raters_finished}/{result.raters} raters finished", ""]
    for experiment in dict.fromkeys(c.experiment for c in result.cells):
        cells = [c for c in result.cells if c.experiment == experiment]
        scenes = list(dict.fromkeys(c.scene for c in cells))
        lines += [f"### {experiment}", "", "| method | " + " | ".join(scenes) + " | average |", "|---" * (len(scenes) + 2) + "|"]
        for method in dict.fromkeys(c.method for c in cells):
            row = {c.scene: c for c in cells if c.method == method}
            means = [row[s].mean for s in scenes if s in row]
            text = [f"{row[s].mean:.2f} ± {row[s].sd:.2f}" if s in row else "---" for s in scenes]
            lines.append(f"| {method} | " + " | ".join(text) + f" | {sum(means) / len(means):.2f} |")
        lines.append("")
    if result.neatnet_above_pose_graph is not None:
        lines.append(f"Raters who rated NeatNet above Pose-Graph (known scenes): {100 * result.neatnet_above_pose_graph:.0f}%")
    return "\n".join(lines)
