"""Sorting studies: each participant puts one scene's objects into 2-5 places by a rule of their own.

The regime a robot meets on a half-tidied shelf: the objects are sorted into places (by category,
colour, use, ...), the robot sees the objects already placed and asks where the others go. Each
simulated participant

- follows one rule: `category` (kitchen, stationery, ...), `subcategory` (cutlery, crockery, ...),
  `attribute` (the colour in the object's name), `function` (eating, working, grooming, ...) or
  `mixture` (one category sorted by subcategory, the rest by category);
- arranges one scene of their own: 2-5 groups under their rule, 2-4 objects each;
- assigns the groups to places at random (their own assignment), the places laid out in their
  own style: a row along the surface at their own depth and spread, objects jittered in a place.

Object names are "<colour> <noun>" over TAXONOMY's nouns (WordNet-style household categories) and
COLOURS: 1,859 possible names of 169 nouns. A seeded share of the nouns is held out: those names never
appear in a training participant's scene, and each test participant has at least one of them
to place. `SortingStudy.dataset` is an ordinary dataset (sim_scenes.dataset), so every method,
`tidysim train` and `tidysim import` read it as any other study; `truth` keeps what the generator
knows (places, each object's place) for scoring.

    study = generate(participants=120, test=40, seed=0)
    study.dataset                      # Dataset: one scene and one submitted arrangement each
    study.truth["p0003"].place_of      # object id -> index of its place
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim_scenes.dataset import Arrangement, Dataset, Participant, Placement, StudyInfo
from sim_scenes.schema import Mesh, Scene, SceneObject, Surface

# category -> subcategory -> nouns (household objects, grouped as WordNet's noun hierarchy does)
TAXONOMY: dict[str, dict[str, list[str]]] = {
    "kitchen": {
        "cutlery": ["fork", "spoon", "knife", "teaspoon", "ladle", "spatula", "whisk", "tongs", "peeler", "chopsticks"],
        "crockery": ["plate", "bowl", "mug", "cup", "saucer", "teapot", "jug", "platter", "tumbler", "glass"],
        "food": [
            "apple",
            "banana",
            "orange",
            "lemon",
            "pear",
            "bread",
            "cheese",
            "pasta",
            "rice",
            "biscuit",
            "tomato",
            "carrot",
            "onion",
            "potato",
            "cereal",
        ],
    },
    "stationery": {
        "writing": ["pen", "pencil", "marker", "crayon", "highlighter", "chalk", "quill"],
        "paper": ["notebook", "envelope", "folder", "notepad", "postcard", "binder", "diary", "calendar"],
        "desk": ["stapler", "scissors", "ruler", "eraser", "sharpener", "paperclip", "calculator", "tape"],
    },
    "electronics": {
        "devices": ["phone", "laptop", "tablet", "camera", "radio", "watch", "console"],
        "peripherals": ["charger", "headphones", "mouse", "keyboard", "remote", "speaker", "battery", "cable"],
    },
    "bathroom": {
        "toiletries": ["toothbrush", "toothpaste", "soap", "shampoo", "razor", "comb", "hairbrush", "lotion", "deodorant"],
        "medicine": ["pills", "bandage", "thermometer", "vitamins", "plaster", "inhaler"],
    },
    "clothing": {
        "garments": ["shirt", "sweater", "jacket", "skirt", "trousers", "dress", "vest"],
        "wearables": ["sock", "glove", "scarf", "hat", "belt", "tie", "cap"],
        "footwear": ["shoe", "sandal", "boot", "slipper", "sneaker"],
    },
    "toys": {
        "toys": ["doll", "ball", "puzzle", "kite", "yoyo", "teddy", "robot", "train"],
        "games": ["dice", "cards", "chess", "dominoes", "marbles"],
    },
    "tools": {
        "hand tools": ["hammer", "screwdriver", "wrench", "pliers", "saw", "chisel", "drill"],
        "hardware": ["nail", "screw", "bolt", "hinge", "washer", "hook"],
    },
    "media": {
        "reading": ["book", "magazine", "newspaper", "comic", "dictionary", "atlas", "map"],
        "recordings": ["dvd", "cd", "vinyl", "cassette"],
    },
    "sports": {
        "equipment": ["racket", "bat", "helmet", "shuttlecock", "dumbbell", "skates", "frisbee", "goggles"],
    },
    "cleaning": {
        "cleaning": ["broom", "mop", "duster", "bucket", "detergent", "bleach", "sponge", "cloth", "brush"],
    },
    "garden": {
        "garden": ["trowel", "seeds", "flowerpot", "vase", "cactus", "hose", "rake", "shears"],
    },
}
# subcategory -> what it is for: a grouping that crosses the categories
FUNCTION: dict[str, str] = {
    "cutlery": "eating",
    "crockery": "eating",
    "food": "eating",
    "writing": "working",
    "paper": "working",
    "desk": "working",
    "devices": "working",
    "peripherals": "working",
    "wearables": "wearing",
    "toiletries": "grooming",
    "medicine": "grooming",
    "cleaning": "grooming",
    "garments": "wearing",
    "footwear": "wearing",
    "toys": "playing",
    "games": "playing",
    "equipment": "playing",
    "reading": "playing",
    "recordings": "playing",
    "hand tools": "making",
    "hardware": "making",
    "garden": "making",
}
COLOURS = ["red", "blue", "green", "yellow", "black", "white", "pink", "purple", "orange", "grey", "brown"]
RULES = ("category", "subcategory", "attribute", "function", "mixture")
SURFACE = Surface(width=1.2, depth=0.6)
PLACE_JITTER = 0.025  # metres: objects of a place around its centre
OBJECT_SIZE = 0.07  # footprint side, metres


@dataclass(frozen=True)
class Item:
    """One object name and what it is: the generator's view of a noun in a colour."""

    noun: str
    colour: str
    category: str
    subcategory: str

    @property
    def name(self) -> str:
        return f"{self.colour} {self.noun}"

    def group(self, rule: str, split_category: str = "") -> str:
        """The group this item falls in under `rule` (mixture: `split_category` by subcategory)."""
        if rule == "category":
            return self.category
        if rule == "subcategory":
            return f"{self.category}/{self.subcategory}"
        if rule == "attribute":
            return self.colour
        if rule == "function":
            return FUNCTION[self.subcategory]
        if rule == "mixture":
            return f"{self.category}/{self.subcategory}" if self.category == split_category else self.category
        raise ValueError(f"unknown rule {rule!r}; rules: {', '.join(RULES)}")


@dataclass
class SortingTruth:
    """What the generator knows of one participant: rule, places and each object's place."""

    rule: str
    places: np.ndarray  # [n_places, 2] place centres (x, y), metres
    place_of: dict[str, int]  # object id -> place index
    item_of: dict[str, Item]  # object id -> its item
    test: bool = False
    split_category: str = ""  # the mixture rule's category sorted by subcategory

    def unseen(self, held_out: set[str]) -> list[str]:
        """Object ids whose noun was held out of training."""
        return [o for o, item in self.item_of.items() if item.noun in held_out]


@dataclass
class SortingStudy:
    dataset: Dataset
    truth: dict[str, SortingTruth]  # participant id -> truth
    held_out: set[str] = field(default_factory=set)  # nouns no training participant saw
    train_ids: list[str] = field(default_factory=list)
    test_ids: list[str] = field(default_factory=list)

    def names(self) -> set[str]:
        return {o.name for s in self.dataset.scenes for o in s.objects}


def all_items() -> list[Item]:
    return [
        Item(noun, colour, cat, sub)
        for cat, subs in TAXONOMY.items()
        for sub, nouns in subs.items()
        for noun in nouns
        for colour in COLOURS
    ]


def place_centres(rng: np.random.Generator, n: int) -> np.ndarray:
    """A participant's row of n places: their own depth (y) and spread along the surface."""
    spread = rng.uniform(0.55, 0.95) * SURFACE.width / 2
    depth = rng.uniform(-0.15, 0.15)
    xs = np.linspace(-spread, spread, n)
    return np.stack([xs, np.full(n, depth) + rng.normal(0, 0.02, n)], axis=1)


def _participant(
    rng: np.random.Generator, pid: str, items: list[Item], test: bool, held_out: set[str]
) -> tuple[Scene, Arrangement, SortingTruth]:
    rule = RULES[rng.integers(len(RULES))]
    split_category = str(rng.choice(list(TAXONOMY)))
    pool = [i for i in items if test or i.noun not in held_out]
    groups: dict[str, list[Item]] = {}
    for item in pool:
        groups.setdefault(item.group(rule, split_category), []).append(item)
    names = sorted(g for g, members in groups.items() if len({m.noun for m in members}) >= 4)
    n_places = int(rng.integers(2, 6))
    chosen = [names[i] for i in rng.choice(len(names), size=min(n_places, len(names)), replace=False)]
    centres = place_centres(rng, len(chosen))
    order = rng.permutation(len(chosen))  # the participant's own assignment of groups to places
    objects: list[SceneObject] = []
    placements: list[Placement] = []
    place_of: dict[str, int] = {}
    item_of: dict[str, Item] = {}
    used_nouns: set[str] = set()
    for g, group in enumerate(chosen):
        members = [m for m in groups[group] if m.noun not in used_nouns]
        if test:  # at least one held-out noun to place in every group that has one
            unseen = [m for m in members if m.noun in held_out]
            seen = [m for m in members if m.noun not in held_out]
            picks = ([unseen[rng.integers(len(unseen))]] if unseen else []) + [seen[i] for i in rng.permutation(len(seen))]
        else:
            picks = [members[i] for i in rng.permutation(len(members))]
        count = int(rng.integers(2, 5))
        taken: list[Item] = []
        for item in picks:
            if item.noun not in used_nouns and len(taken) < count:
                taken.append(item)
                used_nouns.add(item.noun)
        place = int(order[g])
        for item in taken:
            oid = f"o{len(objects):02d}"
            objects.append(
                SceneObject(
                    id=oid, name=item.name, label=item.name, mesh=Mesh(builder="box"), size=(OBJECT_SIZE, OBJECT_SIZE, 0.08)
                )
            )
            xy = centres[place] + rng.normal(0, PLACE_JITTER, 2)
            xy = np.clip(
                xy, [-SURFACE.width / 2 + 0.05, -SURFACE.depth / 2 + 0.05], [SURFACE.width / 2 - 0.05, SURFACE.depth / 2 - 0.05]
            )
            placements.append(Placement(object=oid, x=float(xy[0]), y=float(xy[1]), yaw=0.0))
            place_of[oid], item_of[oid] = place, item
    scene = Scene(
        id=f"sort-{pid}",
        title="Sort these",
        kind="real",
        instructions="Put the objects where they belong.",
        surface=SURFACE,
        objects=objects,
    )
    return (
        scene,
        Arrangement(scene=scene.id, placements=placements),
        SortingTruth(rule, centres, place_of, item_of, test, split_category),
    )


def generate(participants: int = 120, test: int = 40, seed: int = 0, held_out_share: float = 0.2) -> SortingStudy:
    """`participants` training participants and `test` more, each with a scene of their own."""
    rng = np.random.default_rng(seed)
    items = all_items()
    nouns = sorted({i.noun for i in items})
    held_out = {nouns[i] for i in rng.choice(len(nouns), size=math.ceil(held_out_share * len(nouns)), replace=False)}
    scenes, people, truth = [], [], {}
    train_ids: list[str] = []
    test_ids: list[str] = []
    for k in range(participants + test):
        is_test = k >= participants
        pid = f"p{k:04d}"
        scene, arrangement, known = _participant(rng, pid, items, is_test, held_out)
        scenes.append(scene)
        people.append(Participant(id=pid, simulated=True, arrangements=[arrangement]))
        truth[pid] = known
        (test_ids if is_test else train_ids).append(pid)
    dataset = Dataset(
        study=StudyInfo(name=f"sorting-{seed}", title="Sorting study", scenes=[s.id for s in scenes]),
        scenes=scenes,
        participants=people,
    )
    return SortingStudy(dataset, truth, held_out, train_ids, test_ids)


def observation_split(rng: np.random.Generator, truth: SortingTruth, held_out: set[str]) -> tuple[list[str], list[str]]:
    """(observed, to place) object ids of a test participant's scene: in every place one object
    to place (a held-out noun where the place has one) and the rest observed; a place of one
    object keeps it observed."""
    observed, asked = [], []
    by_place: dict[int, list[str]] = {}
    for oid, place in truth.place_of.items():
        by_place.setdefault(place, []).append(oid)
    for members in by_place.values():
        if len(members) < 2:
            observed += members
            continue
        unseen = [o for o in members if truth.item_of[o].noun in held_out]
        pick = unseen[0] if unseen else members[rng.integers(len(members))]
        asked.append(pick)
        observed += [o for o in members if o != pick]
    return observed, asked


def right_place(truth: SortingTruth, object_id: str, x: float, y: float) -> bool:
    """Whether (x, y) is nearest to the object's own place."""
    nearest = int(np.argmin(np.hypot(truth.places[:, 0] - x, truth.places[:, 1] - y)))
    return nearest == truth.place_of[object_id]
