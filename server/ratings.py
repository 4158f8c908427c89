"""The blinded rating study of the paper's user evaluation.

A round takes a trained NeatNet version and test participants. For every test participant and
every experiment's test scene it generates the arrangements of the methods the paper compares
there (Tables 1, 3 and 4), stores them in a random order per rater, and gives each rater a token.
Raters see arrangements only, never which method made them; results are aggregated here.
"""

from __future__ import annotations

import csv
import io
import random
import statistics
from collections import defaultdict
from collections.abc import Callable
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session, noload

from model import embeddings
from model.experiments.data import StudyData
from model.methods.base import Method, NotApplicable, Target, get_method
from model.methods.neatnet_methods import NeatNetMethod
from server import crud, datasets, model_registry
from server import models as m
from server.db import engine_for, writing
from server.jobs import run_in_background
from server.schemas import (
    RATED_EXPERIMENTS,
    RaterItems,
    RaterOut,
    RaterProgress,
    RatingCell,
    RatingIn,
    RatingItemOut,
    RatingOut,
    RatingResults,
    RatingRoundIn,
    RatingRoundOut,
    RatingRoundSummary,
)
from server.security import hash_secret, matches, new_public_id, new_secret
from sim_scenes.dataset import Placement

QUESTION = "How tidy is this arrangement, according to your own preferences? (0 = completely untidy, 10 = perfectly tidy)"
METHODS = {
    "known-scene": ["Mean-Position", "NeatNet-No-Prefs", "Pose-Graph", "Positive-Example", "NeatNet"],
    "unseen-object": ["Mean-With-Offset", "Nearest-Neighbour", "Weighted-kNN-Regression", "NeatNet"],
    "new-scene": ["Mean-Position", "Random-User", "kNN-Scene-Projection", "NeatNet"],
}
SEEDED = ("Random-Position", "Mean-With-Offset", "Random-User", "Pose-Graph")

Generated = tuple[str, str, str, dict[str, Any]]  # experiment, scene id, method, object -> Pose
_ORDER = random.SystemRandom()  # rater item order: unpredictable, never stored or shown


# --- generation ---------------------------------------------------------------------------------


class _Methods:
    """Baselines fitted on demand on the training users' arrangements of some scenes, and the
    round's NeatNet (with its zero-vector ablation sharing the same network)."""

    def __init__(self, study: StudyData, neatnet: NeatNetMethod, seed: int) -> None:
        self.study, self.neatnet, self.seed = study, neatnet, seed
        self._fitted: dict[tuple[str, tuple[str, ...]], Method] = {}
        no_prefs = get_method("NeatNet-No-Prefs")
        assert isinstance(no_prefs, NeatNetMethod)  # the ablation is a NeatNet decoding with u = 0
        self.no_prefs = no_prefs
        self.no_prefs.share_from(neatnet)

    def get(self, name: str, scene_ids: list[str]) -> Method:
        if name == "NeatNet":
            return self.neatnet
        if name == "NeatNet-No-Prefs":
            return self.no_prefs
        key = (name, tuple(scene_ids))
        if key not in self._fitted:
            method = get_method(name, **({"seed": self.seed} if name in SEEDED else {}))
            method.fit(self.study.training(scene_ids))
            self._fitted[key] = method
        return self._fitted[key]


def _predict(methods: _Methods, experiment: str, scene_ids: list[str], examples: Any, target: Any) -> list[tuple[str, dict]]:
    out = []
    for name in METHODS[experiment]:
        try:
            out.append((name, methods.get(name, scene_ids).predict(examples, target)))
        except NotApplicable:
            continue  # e.g. Positive-Example for an object the user never placed
    return out


def generate(
    study: StudyData, neatnet: NeatNetMethod, model_scenes: list[str], experiments: list[str], seed: int
) -> dict[str, list[Generated]]:
    """user id -> the arrangements to rate, for every experiment the model's scenes allow."""

    methods = _Methods(study, neatnet, seed)
    scenes = [s for s in study.dataset.study.scenes if s in model_scenes]
    items: dict[str, list[Generated]] = defaultdict(list)
    if "known-scene" in experiments:
        for scene_id in scenes:
            scene = study.scenes[scene_id]
            for user in study.test_users([scene_id]):
                target = Target(scene, sorted(user.arrangements[scene_id]))
                for name, poses in _predict(methods, "known-scene", [scene_id], user.only([scene_id]), target):
                    items[user.user_id].append(("known-scene", scene_id, name, poses))
    if "unseen-object" in experiments:
        for scene_id in scenes:
            scene = study.scenes[scene_id]
            for obj in (o for o in scene.objects if o.held_out):
                for user in study.test_users([scene_id], with_held_out=True):
                    if obj.id not in user.arrangements[scene_id]:
                        continue
                    examples = user.only([scene_id]).without(scene_id, [obj.id])
                    context = examples.arrangements[scene_id]
                    for name, poses in _predict(methods, "unseen-object", [scene_id], examples, Target(scene, [obj.id])):
                        items[user.user_id].append(("unseen-object", scene_id, name, {**context, **poses}))
    pair = [s for s in scenes if study.scenes[s].kind == "abstract"][:2]
    if "new-scene" in experiments and len(pair) == 2:
        for target_id, example_id in (pair, pair[::-1]):
            scene = study.scenes[target_id]
            for user in study.test_users(pair):
                target = Target(scene, sorted(user.arrangements[target_id]))
                for name, poses in _predict(methods, "new-scene", pair, user.only([example_id]), target):
                    items[user.user_id].append(("new-scene", target_id, name, poses))
    return items


def create_round(session: Session, study: m.Study, body: RatingRoundIn, actor: str) -> RatingRoundOut:
    """Generate and store a round; commits. Generating fits every compared baseline (seconds to
    minutes), so it runs with no transaction open: participants' saves never wait for it (on
    SQLite a write transaction holds the database's one writer lock, in every process). Only
    storing the round is a write transaction, a short one. Generating runs in a background process
    (server/jobs.py), so it never holds this process's GIL or a core the server needs."""

    _refuse_taken_name(session, study, body.name)
    version = (
        model_registry.get_version(session, study, body.model_version)
        if body.model_version is not None
        else model_registry.resolve(session, study, None)
    )
    if version.method != "NeatNet":
        raise crud.InvalidInput(("body", "model_version"), f"a rating round needs a NeatNet model, not {version.method}")
    dataset = datasets.export_study(session, study.name)
    known = {p.id for p in dataset.participants}
    raters = body.participants or list(version.metrics.get("test_participants", []))
    if not raters:
        raise crud.InvalidInput(("body", "participants"), "name the test participants (the model records none)")
    for i, pid in enumerate(raters):
        if pid not in known:
            raise crud.InvalidInput(("body", "participants", i), f"no participant {pid!r} in study {study.name!r}")
    train = [p.id for p in dataset.participants if p.id not in set(raters)]
    session.commit()  # ends the read transaction (loaded objects stay usable) before the long part
    database_url = session.get_bind().engine.url.render_as_string(hide_password=False)
    generated = run_in_background(
        _generate_round,
        database_url,
        version.id,
        embeddings.SETTINGS,
        dataset,
        train,
        list(raters),
        version.scenes,
        list(body.experiments or RATED_EXPERIMENTS),
        body.seed,
    )
    with writing(session):
        _refuse_taken_name(session, study, body.name)  # another round of that name may have been stored meanwhile
        out = _store_round(session, study, version, body, raters, generated)
        crud.audit(session, actor, "create_rating_round", f"{study.name}/{body.name}")
    return out


def _generate_round(
    database_url: str,
    version_id: int,
    embedding_settings: Any,
    dataset: Any,
    train: list[str],
    raters: list[str],
    scenes: list[str],
    experiments: list[str],
    seed: int,
) -> dict[str, list[Generated]]:
    """`generate` in the background process (server/jobs.py): the model loaded there, from the
    version's files, with the same word vectors."""

    embeddings.configure(embedding_settings.source, embedding_settings.cache_dir)
    with Session(engine_for(database_url)) as session:
        neatnet = model_registry.load_version(session, session.get_one(m.ModelVersion, version_id))
    assert isinstance(neatnet, NeatNetMethod), neatnet  # create_round accepts NeatNet versions only
    return generate(StudyData(dataset, train, raters), neatnet, scenes, experiments, seed)


def _refuse_taken_name(session: Session, study: m.Study, name: str) -> None:
    """Names are unique within a study only: a study's key learns nothing of other studies' rounds."""
    taken = select(m.RatingRound.id).where(m.RatingRound.study_id == study.id, m.RatingRound.name == name)
    if session.scalar(taken) is not None:
        raise crud.Conflict(f"study {study.name!r} already has a rating round named {name!r}")


def _store_round(
    session: Session,
    study: m.Study,
    version: m.ModelVersion,
    body: RatingRoundIn,
    raters: list[str],
    generated: dict[str, list[Generated]],
) -> RatingRoundOut:
    scene_pk = {link.scene.scene_id: link.scene.id for link in study.scene_links}
    round_ = m.RatingRound(name=body.name, study_id=study.id, model_version_id=version.id, seed=body.seed)
    session.add(round_)
    session.flush()
    out = []
    for index, pid in enumerate(raters):
        participant = crud.get_participant(session, study, pid)
        token = new_secret("tsr_")
        rater = m.Rater(
            public_id=new_public_id("r"), round_id=round_.id, participant_id=participant.id, token_hash=hash_secret(token)
        )
        session.add(rater)
        session.flush()
        todo = list(generated.get(pid, []))
        # Blinded: the order comes from the operating system's randomness, drawn afresh for every
        # rater and kept nowhere, so neither the round's seed, the rater's index nor the public
        # source predicts it (from a seeded shuffle a rater could recover every method).
        _ORDER.shuffle(todo)
        session.add_all(
            m.RatingItem(
                public_id=new_public_id("i"),
                rater_id=rater.id,
                position=position,
                experiment=experiment,
                scene_pk=scene_pk[scene_id],
                method=method,
                poses={o: [p.x, p.y, p.yaw] for o, p in poses.items()},
            )
            for position, (experiment, scene_id, method, poses) in enumerate(todo)
        )
        out.append(RaterOut(rater_id=rater.public_id, participant_id=pid, token=token, items=len(todo)))
    session.flush()
    return RatingRoundOut(name=round_.name, study=study.name, model_version=version.version, raters=out)


# --- raters ----------------------------------------------------------------------------------


def rater_for_token(session: Session, token: str) -> m.Rater | None:
    rater = session.scalar(select(m.Rater).where(m.Rater.token_hash == hash_secret(token)))
    if rater is None or not matches(token, rater.token_hash):
        return None
    return rater


def rater_items(session: Session, rater: m.Rater) -> RaterItems:
    round_ = session.get(m.RatingRound, rater.round_id)
    items = session.scalars(select(m.RatingItem).where(m.RatingItem.rater_id == rater.id).order_by(m.RatingItem.position))
    return RaterItems(
        round=round_.name if round_ else "",
        state=rater.state,
        question=QUESTION,
        items=[
            RatingItemOut(
                item_id=item.public_id,
                position=item.position,
                scene=item.scene.definition,
                placements=[Placement(object=o, x=x, y=y, yaw=yaw) for o, (x, y, yaw) in item.poses.items()],
                rating=item.rating,
                seq=item.seq,
            )
            for item in items
        ],
    )


def rate(session: Session, rater: m.Rater, item_id: str, body: RatingIn) -> RatingOut:
    """Idempotent by seq, like autosaves: a replayed or late rating never overwrites a newer one."""
    if rater.state == "finished":
        raise crud.Conflict("these ratings have already been submitted")
    item = session.scalar(
        # No eager join of the scene: PostgreSQL refuses FOR UPDATE on the nullable side of the
        # outer join that the relationship would add.
        select(m.RatingItem)
        .options(noload(m.RatingItem.scene))
        .where(m.RatingItem.public_id == item_id, m.RatingItem.rater_id == rater.id)
        .with_for_update()
    )
    if item is None:
        raise crud.NotFound(f"no item {item_id!r} for this rater")
    if body.seq <= item.seq:
        return RatingOut(item_id=item_id, seq=item.seq, rating=item.rating, applied=False)
    if body.seq > item.seq + crud.SEQ_STEP:  # the same bound as an autosave: no rating locked by a huge seq
        raise crud.Conflict(
            f"seq {body.seq} jumps more than {crud.SEQ_STEP} above the stored seq {item.seq}; continue from {item.seq + 1}"
        )
    session.execute(
        update(m.RatingItem).where(m.RatingItem.id == item.id).values(rating=body.rating, seq=body.seq, updated_at=m.utcnow())
    )
    return RatingOut(item_id=item_id, seq=body.seq, rating=body.rating, applied=True)


def submit(session: Session, rater: m.Rater) -> None:
    unrated = session.scalars(
        select(m.RatingItem.position).where(m.RatingItem.rater_id == rater.id, m.RatingItem.rating.is_(None))
    ).all()
    if unrated:
        raise crud.Conflict(f"{len(unrated)} arrangement(s) not yet rated (positions {', '.join(str(p + 1) for p in unrated)})")
    if rater.state != "finished":
        rater.state, rater.finished_at = "finished", m.utcnow()
        session.flush()


# --- results ---------------------------------------------------------------------------------


def get_round(session: Session, study: m.Study, name: str) -> m.RatingRound:
    """The study's round of this name (names are unique within a study)."""
    round_ = session.scalar(select(m.RatingRound).where(m.RatingRound.study_id == study.id, m.RatingRound.name == name))
    if round_ is None:
        raise crud.NotFound(f"study {study.name!r} has no rating round named {name!r}")
    return round_


class AmbiguousRound(crud.Conflict):
    """A round name without its study that several of the studies the caller reaches use."""

    def __init__(self, name: str, studies: list[str]) -> None:
        self.studies = studies
        super().__init__(f"the studies {', '.join(studies)} each have a rating round named {name!r}: name the study")


def find_round(session: Session, name: str, may: Callable[[str], bool]) -> tuple[m.Study, m.RatingRound]:
    """The one round of this name in the studies `may` admits. Rounds of other studies count as
    not there, and their studies are never named: the answer is the same as if they did not exist."""
    found = [
        (study, round_)
        for round_, study in session.execute(
            select(m.RatingRound, m.Study)
            .join(m.Study, m.Study.id == m.RatingRound.study_id)
            .where(m.RatingRound.name == name)
            .order_by(m.Study.name)
        ).tuples()
        if may(study.name)
    ]
    if not found:
        raise crud.NotFound(f"no rating round named {name!r}")
    if len(found) > 1:
        raise AmbiguousRound(name, [study.name for study, _ in found])
    return found[0]


def rounds_of(session: Session, study: m.Study) -> list[RatingRoundSummary]:
    """The study's rounds, newest first, with each rater's progress (items rated of all): one
    query for the rounds, one aggregate for every rater of them."""
    rounds = session.execute(
        select(m.RatingRound, m.ModelVersion.version)
        .outerjoin(m.ModelVersion, m.ModelVersion.id == m.RatingRound.model_version_id)
        .where(m.RatingRound.study_id == study.id)
        .order_by(m.RatingRound.created_at.desc(), m.RatingRound.id.desc())
    ).all()
    progress = session.execute(
        select(
            m.Rater.round_id,
            m.Rater.public_id,
            m.ParticipantRow.public_id,
            m.Rater.state,
            m.Rater.finished_at,
            func.count(m.RatingItem.id),
            func.count(m.RatingItem.rating),
        )
        .join(m.RatingRound, m.RatingRound.id == m.Rater.round_id)
        .outerjoin(m.ParticipantRow, m.ParticipantRow.id == m.Rater.participant_id)
        .outerjoin(m.RatingItem, m.RatingItem.rater_id == m.Rater.id)
        .where(m.RatingRound.study_id == study.id)
        .group_by(m.Rater.id, m.Rater.round_id, m.Rater.public_id, m.ParticipantRow.public_id, m.Rater.state, m.Rater.finished_at)
        .order_by(m.Rater.id)
    ).all()
    raters: dict[int, list[RaterProgress]] = defaultdict(list)
    for round_id, rater_id, participant_id, state, finished_at, items, rated in progress:
        raters[round_id].append(
            RaterProgress(
                rater_id=rater_id, participant_id=participant_id, state=state, items=items, rated=rated, finished_at=finished_at
            )
        )
    return [
        RatingRoundSummary(
            name=r.name, study=study.name, model_version=version, seed=r.seed, created_at=r.created_at, raters=raters[r.id]
        )
        for r, version in rounds
    ]


def _rows(session: Session, round_: m.RatingRound) -> list[tuple[m.Rater, m.RatingItem]]:
    return list(
        session.execute(
            select(m.Rater, m.RatingItem)
            .join(m.RatingItem, m.RatingItem.rater_id == m.Rater.id)
            .where(m.Rater.round_id == round_.id)
            .order_by(m.Rater.id, m.RatingItem.position)
        ).tuples()
    )


def results(session: Session, round_: m.RatingRound) -> RatingResults:
    """Mean and sd of the ratings per experiment x scene x method (the paper's Tables 1, 3, 4), and
    the share of raters who rated NeatNet above Pose-Graph on known scenes."""
    rows = _rows(session, round_)
    groups: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    per_rater: dict[int, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for rater, item in rows:
        if item.rating is None:
            continue
        groups[(item.experiment, item.scene.scene_id, item.method)].append(item.rating)
        if item.experiment == "known-scene":
            per_rater[rater.id][item.method].append(item.rating)
    cells = [
        RatingCell(
            experiment=e, scene=s, method=meth, n=len(v), mean=statistics.fmean(v), sd=statistics.stdev(v) if len(v) > 1 else 0.0
        )
        for (e, s, meth), v in sorted(groups.items())
    ]
    pairs = [r for r in per_rater.values() if r.get("NeatNet") and r.get("Pose-Graph")]
    share = sum(statistics.fmean(r["NeatNet"]) > statistics.fmean(r["Pose-Graph"]) for r in pairs) / len(pairs) if pairs else None
    raters = {rater.id: rater for rater, _ in rows}
    return RatingResults(
        round=round_.name,
        raters=len(raters),
        raters_finished=sum(r.state == "finished" for r in raters.values()),
        cells=cells,
        neatnet_above_pose_graph=share,
    )


def ratings_csv(session: Session, round_: m.RatingRound) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["round", "rater_id", "participant_id", "position", "experiment", "scene", "method", "rating"])
    for rater, item in _rows(session, round_):
        participant = session.get(m.ParticipantRow, rater.participant_id) if rater.participant_id else None
        writer.writerow(
            [
                round_.name,
                rater.public_id,
                participant.public_id if participant else "",
                item.position,
                item.experiment,
                item.scene.scene_id,
                item.method,
                "" if item.rating is None else item.rating,
            ]
        )
    return out.getvalue()
