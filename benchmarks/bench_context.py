"""What the robot sees: objects to place on a half-sorted surface, per method and word vectors.

A sorting study (sim_scenes/sorting.py): every participant sorted one scene of their own into 2-5
places by their own rule (category, subcategory, colour, function, mixtures) and their own
assignment of groups to places. For each test participant the robot sees all but one object of
every place and asks for the others, at least one of them a name no training participant had.

Reported per method and embedding backend, in one run:
- right place: the share of asked objects whose answer is nearest their own place (all; unseen names);
- mirror probe: the share of scenes whose answers move by more than 1 cm when the observed objects
  are mirrored (x -> -x): a method that ignores what it sees moves none.

    .venv/bin/python benchmarks/bench_context.py                 # writes docs/benchmarks.md
    .venv/bin/python benchmarks/bench_context.py --backends glove-6b-50d --no-write
"""

from __future__ import annotations

import argparse
import ast
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.report import replace_section
from model import embeddings
from model.data import Pose, Target
from model.methods.base import Method, TrainingData, UserExamples, get_method
from sim_scenes.sorting import Item, SortingStudy, SortingTruth, all_items, generate, observation_split, right_place

BACKENDS = ("glove-6b-50d", "all-minilm-l6-v2", "all-mpnet-base-v2")
CEILING = "Ceiling: told the rule and every training noun's group"
MOVED = 0.01  # metres: an answer "moves" beyond this
METHODS: list[tuple[str, str, dict]] = [  # (row, registry name, options)
    ("NeatNet", "NeatNet", {}),
    ("NeatNet-No-Prefs", "NeatNet-No-Prefs", {}),
    ("Nearest-Neighbour", "Nearest-Neighbour", {}),
    ("Weighted-kNN (k=1)", "Weighted-kNN-Regression", {"k": 1}),
    ("Weighted-kNN (k=3, default)", "Weighted-kNN-Regression", {}),
    ("Mean-With-Offset", "Mean-With-Offset", {}),
]


@dataclass
class Query:
    pid: str
    examples: UserExamples
    mirrored: UserExamples
    target: Target


def queries(study: SortingStudy, seed: int) -> list[Query]:
    rng = np.random.default_rng(seed + 1)
    scenes = {s.id: s for s in study.dataset.scenes}
    out = []
    for p in study.dataset.participants:
        if p.id not in study.test_ids:
            continue
        arrangement = p.arrangements[0]
        scene = scenes[arrangement.scene]
        observed, asked = observation_split(rng, study.truth[p.id], study.held_out)
        seen = {pl.object: Pose(pl.x, pl.y, pl.yaw) for pl in arrangement.placements if pl.object in set(observed)}
        mirror = {o: Pose(-pose.x, pose.y, pose.yaw) for o, pose in seen.items()}
        out.append(
            Query(
                p.id,
                UserExamples(p.id, {scene.id: seen}, {scene.id: scene}),
                UserExamples(p.id, {scene.id: mirror}, {scene.id: scene}),
                Target(scene, asked),
            )
        )
    return out


def training_data(study: SortingStudy) -> TrainingData:
    scenes = {s.id: s for s in study.dataset.scenes}
    users, chosen = [], set(study.train_ids)
    for p in study.dataset.participants:
        if p.id in chosen:
            a = p.arrangements[0]
            users.append(UserExamples(p.id, {a.scene: {pl.object: Pose(pl.x, pl.y, pl.yaw) for pl in a.placements}}))
    return TrainingData({s: scenes[s] for u in users for s in u.arrangements}, users, study.dataset)


def shares(study: SortingStudy, outcomes: list[tuple[str, bool]]) -> dict[str, float]:
    """(noun, at the right place) per asked object -> the shares at the right place (all; held-out nouns)."""
    unseen = [ok for noun, ok in outcomes if noun in study.held_out]
    right = sum(ok for _, ok in outcomes)
    return {"right": right / len(outcomes), "unseen": sum(unseen) / max(len(unseen), 1), "asked": len(outcomes)}


def score(method: Method, study: SortingStudy, work: list[Query]) -> dict[str, float]:
    answers = method.predict_many([(q.examples, q.target) for q in work])
    mirrored = method.predict_many([(q.mirrored, q.target) for q in work])
    outcomes = [
        (study.truth[q.pid].item_of[oid].noun, right_place(study.truth[q.pid], oid, pose.x, pose.y))
        for q, answer in zip(work, answers)
        for oid, pose in answer.items()
    ]
    moved = sum(any(pose.distance(other[o]) > MOVED for o, pose in answer.items()) for answer, other in zip(answers, mirrored))
    return {**shares(study, outcomes), "moved": moved / len(work)}


def same_group(truth: SortingTruth, place_object: str, subcategory: str) -> bool:
    """Whether a noun of `subcategory` ("category/subcategory") belongs at a place's object under the
    participant's rule."""
    category, sub = subcategory.split("/", 1)
    noun = Item("", "", category, sub)
    return noun.group(truth.rule, truth.split_category) == truth.item_of[place_object].group(truth.rule, truth.split_category)


def ceiling(study: SortingStudy, work: list[Query]) -> dict[str, float]:
    """What the word vectors allow: an oracle told each participant's rule (colour: the colour word)
    and every training noun's subcategory, placing an asked object at the place whose group a
    logistic regression on the noun's vector (fitted to the training nouns) finds most likely."""
    from sklearn.linear_model import LogisticRegression  # noqa: PLC0415 scikit-learn only in this row

    nouns = sorted({(i.noun, f"{i.category}/{i.subcategory}") for i in all_items()})
    vectors, _ = embeddings.get_embedder().embed([n for n, _ in nouns])
    vectors = vectors / np.linalg.norm(vectors, axis=1, keepdims=True)
    known = np.array([n not in study.held_out for n, _ in nouns])
    classifier = LogisticRegression(C=10, max_iter=3000).fit(vectors[known], [g for (_, g), k in zip(nouns, known) if k])
    row = {n: i for i, (n, _) in enumerate(nouns)}
    probability = classifier.predict_proba(vectors)  # [nouns, subcategories]
    outcomes = []
    for q in work:
        truth = study.truth[q.pid]
        places: dict[int, str] = {}  # place -> one of its observed objects
        for o in q.examples.arrangements[q.target.scene.id]:
            places.setdefault(truth.place_of[o], o)
        for oid in q.target.object_ids:
            item = truth.item_of[oid]
            if truth.rule == "attribute":
                ok = any(truth.item_of[o].colour == item.colour and p == truth.place_of[oid] for p, o in places.items())
            else:
                p_row = probability[row[item.noun]]
                score = {
                    p: sum(pr for g, pr in zip(classifier.classes_, p_row) if same_group(truth, o, g)) for p, o in places.items()
                }
                ok = max(score, key=score.get) == truth.place_of[oid]
            outcomes.append((item.noun, ok))
    return {**shares(study, outcomes), "moved": float("nan")}


def run(args: argparse.Namespace) -> tuple[str, dict]:
    study = generate(args.participants, args.test, args.seed)
    work = queries(study, args.seed)
    train = training_data(study)
    rows: dict[tuple[str, str], dict] = {}
    seconds: dict[str, float] = {}
    for backend in args.backends:
        embeddings.configure(backend, Path(args.cache) if args.cache else None)
        fitted: dict[str, Method] = {}
        for row, name, options in METHODS:
            start = time.perf_counter()
            if name == "NeatNet-No-Prefs":
                method = get_method(name)
                method.share_from(fitted["NeatNet"])
            elif name == "NeatNet":
                overrides = {"epochs": args.epochs, "observed_input": True, "word_parts": True, **dict(args.set)}
                method = get_method(name, overrides=overrides, seed=args.seed)
                method.fit(train)
            else:
                method = get_method(name).with_options(**options) if options else get_method(name)
                method.fit(train)
            fitted[name] = method
            rows[(row, backend)] = score(method, study, work)
            seconds[f"{row} / {backend}"] = time.perf_counter() - start
            print(f"{backend:18s} {row:28s} {rows[(row, backend)]}  {seconds[f'{row} / {backend}']:.0f} s", flush=True)
        rows[(CEILING, backend)] = ceiling(study, work)
        print(f"{backend:18s} {CEILING} {rows[(CEILING, backend)]}", flush=True)
    return table(study, work, rows, args), seconds


def table(study: SortingStudy, work: list[Query], rows: dict, args: argparse.Namespace) -> str:
    names = study.names()
    unseen_names = {o.name for s in study.dataset.scenes for o in s.objects if o.name.split(" ", 1)[1] in study.held_out}
    asked = sum(len(q.target.object_ids) for q in work)
    head = "| method | " + " | ".join(f"{b}: right place (unseen names) | {b}: mirror moves" for b in args.backends) + " |"
    lines = [head, "|---|" + "---|---|" * len(args.backends)]
    for row in [m[0] for m in METHODS] + [CEILING]:
        cells = []
        for b in args.backends:
            r = rows[(row, b)]
            moved = "-" if np.isnan(r["moved"]) else f"{100 * r['moved']:.0f}%"
            cells += [f"{100 * r['right']:.1f}% ({100 * r['unseen']:.1f}%)", moved]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    load = os.getloadavg()
    return "\n".join(
        [
            f"`.venv/bin/python benchmarks/bench_context.py --participants {args.participants} --test {args.test} "
            f"--seed {args.seed} --epochs {args.epochs}{''.join(f' --set {k}={v!r}' for k, v in args.set)}` (load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}).",
            "",
            f"A sorting study of {len(study.train_ids)} training and {len(study.test_ids)} test participants, one scene each "
            f"({len(names)} distinct object names, {len(unseen_names)} of them with one of the {len(study.held_out)} held-out "
            f"nouns, never in training); {asked} objects asked, the rest of each scene observed. Right place: the answer is "
            f"nearest the object's own place; in brackets, of the objects with held-out names. Mirror moves: the share of "
            f"the {len(work)} scenes whose answers move by more than {100 * MOVED:.0f} cm when the observed objects are "
            "mirrored (x -> -x).",
            "",
            *lines,
        ]
    )


def setting(text: str) -> tuple[str, object]:
    field, _, value = text.partition("=")
    try:
        return field, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        raise argparse.ArgumentTypeError(f"{text!r}: FIELD=VALUE with a Python literal value") from None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--participants", type=int, default=120, help="training participants")
    parser.add_argument("--test", type=int, default=40, help="test participants")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--epochs",
        type=int,
        default=150,
        help="NeatNet's epochs (the own-scene preset's; more fit the training users, not the test users)",
    )
    parser.add_argument("--backends", type=lambda s: s.split(","), default=list(BACKENDS))
    parser.add_argument(
        "--set", action="append", default=[], type=setting, metavar="FIELD=VALUE", help="a NeatNetConfig field for NeatNet"
    )
    parser.add_argument("--cache", default=None, help="embeddings cache folder (default: a temporary one)")
    parser.add_argument("--no-write", action="store_true", help="print, do not write docs/benchmarks.md")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        args.cache = args.cache or tmp
        body, _ = run(args)
    print(body)
    if not args.no_write:
        replace_section("What the robot sees (sorting study)", body)


if __name__ == "__main__":
    main()
