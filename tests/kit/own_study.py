"""A researcher's own study, generated without `tidysim simulate`: four scenes authored here and
a population from a small generator of its own.

The generator's rules (independent of sim_scenes.simulated): every person has two latent factors
z ~ N(0, I). Each object belongs to a group (drinks, stationery, ...); a group sits at a fixed
spot of its scene, its objects side by side, and the whole group moves by A_g z, a 2 x 2 matrix
per group (so groups move differently for the same person). What a person submits is that ideal
plus 1 cm of noise per axis. The labels are the signs of z ("side" left / right, "depth" front /
back). It writes the dataset and the truth sidecar as plain JSON, as an outside tool would.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

# scene id -> (surface width, depth), objects (id, group, footprint x, y), the held-out object
SCENES = {
    "kitchen_counter": (
        (1.0, 0.6),
        [
            ("kettle", "hot", 0.16, 0.16),
            ("toaster", "hot", 0.26, 0.16),
            ("cup", "drink", 0.08, 0.08),
            ("mug", "drink", 0.09, 0.09),
            ("plate", "dish", 0.22, 0.22),
            ("spoon", "dish", 0.03, 0.15),
        ],
        "mug",
    ),
    "vanity_shelf": (
        (0.9, 0.35),
        [
            ("toothbrush", "teeth", 0.02, 0.18),
            ("toothpaste", "teeth", 0.05, 0.18),
            ("soap", "wash", 0.08, 0.06),
            ("comb", "hair", 0.04, 0.17),
            ("razor", "hair", 0.04, 0.14),
        ],
        None,
    ),
    "bedside_table": (
        (0.6, 0.45),
        [
            ("lamp", "light", 0.16, 0.16),
            ("clock", "light", 0.10, 0.06),
            ("book", "read", 0.15, 0.22),
            ("glasses", "read", 0.14, 0.05),
            ("phone", "device", 0.07, 0.15),
        ],
        None,
    ),
    "desk_corner": (
        (1.0, 0.6),
        [
            ("laptop", "work", 0.33, 0.23),
            ("notebook", "work", 0.15, 0.21),
            ("pen", "stationery", 0.015, 0.14),
            ("pencil", "stationery", 0.015, 0.17),
            ("stapler", "stationery", 0.04, 0.14),
        ],
        None,
    ),
}
NOISE = 0.01  # m per axis
FACTOR_SCALE = 0.1  # m of group movement per unit of z


def scene_definition(scene_id: str) -> dict:
    (width, depth), objects, held_out = SCENES[scene_id]
    return {
        "id": scene_id,
        "version": 1,
        "title": scene_id.replace("_", " "),
        "kind": "real",
        "instructions": "Tidy the objects the way you like them.",
        "surface": {"width": width, "depth": depth},
        "objects": [
            {
                "id": o,
                "name": o,
                "label": o,
                "mesh": {"builder": "box"},
                "size": [sx, sy, 0.05],
                **({"held_out": True} if o == held_out else {}),
            }
            for o, _, sx, sy in objects
        ],
    }


def write_scene_files(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for scene_id in SCENES:
        path = folder / f"{scene_id}.yaml"
        path.write_text(yaml.safe_dump(scene_definition(scene_id), sort_keys=False))
        paths.append(path)
    return paths


def _layout(scene_id: str, rng: np.random.Generator) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Each group's spot (spread over the surface) and movement matrix, and each object's place in its group."""
    (width, depth), objects, _ = SCENES[scene_id]
    groups = list(dict.fromkeys(g for _, g, _, _ in objects))
    spots = {
        g: np.array([(i + 0.5) / len(groups) - 0.5, 0.0]) * [width * 0.8, 1] + [0, rng.uniform(-0.3, 0.3) * depth]
        for i, g in enumerate(groups)
    }
    movement = {g: FACTOR_SCALE * rng.normal(0, 1, (2, 2)) for g in groups}
    places = {}
    for g in groups:
        members = [(o, sx) for o, group, sx, _ in objects if group == g]
        x = -sum(sx for _, sx in members) / 2 - 0.01 * (len(members) - 1) / 2
        for o, sx in members:
            places[o] = spots[g] + [x + sx / 2, 0.0]
            x += sx + 0.01
    return places, {o: movement[g] for o, g, _, _ in objects}


def generate(n: int, seed: int) -> tuple[dict, dict]:
    """(dataset, truth sidecar) as JSON documents."""
    rng = np.random.default_rng(seed)
    layouts = {s: _layout(s, rng) for s in SCENES}
    participants, truth = [], []
    for i in range(n):
        z = rng.normal(0, 1, 2)
        ideal, arrangements = {}, []
        for scene_id, (places, movement) in layouts.items():
            (width, depth), *_ = SCENES[scene_id]
            limit = np.array([width, depth]) / 2 - 0.06
            poses = {o: np.clip(places[o] + movement[o] @ z, -limit, limit) for o in places}
            ideal[scene_id] = [{"object": o, "x": float(p[0]), "y": float(p[1]), "yaw": 0.0} for o, p in poses.items()]
            noisy = {o: np.clip(p + rng.normal(0, NOISE, 2), -limit, limit) for o, p in poses.items()}
            arrangements.append(
                {
                    "scene": scene_id,
                    "state": "submitted",
                    "placements": [{"object": o, "x": float(p[0]), "y": float(p[1]), "yaw": 0.0} for o, p in noisy.items()],
                }
            )
        pid = f"u{i:03d}"
        participants.append({"id": pid, "arrangements": arrangements})
        truth.append(
            {
                "participant_id": pid,
                "ideal": ideal,
                "labels": {"side": "right" if z[0] > 0 else "left", "depth": "back" if z[1] > 0 else "front"},
            }
        )
    dataset = {
        "format": "tidysim-dataset",
        "version": 1,
        "study": {"name": "own", "scenes": list(SCENES)},
        "scenes": [scene_definition(s) for s in SCENES],
        "participants": participants,
    }
    sidecar = {
        "format": "tidysim-truth",
        "version": 2,
        "study": "own",
        "generator": {"name": "tests/kit/own_study.py", "seed": seed},
        "participants": truth,
    }
    return dataset, sidecar


def write_study(folder: Path, n: int, seed: int) -> Path:
    """own.json and own.truth.json in `folder`; returns the dataset's path."""
    dataset, sidecar = generate(n, seed)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "own.json").write_text(json.dumps(dataset))
    (folder / "own.truth.json").write_text(json.dumps(sidecar))
    return folder / "own.json"
