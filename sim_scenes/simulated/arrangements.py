"""A person's arrangements of a scene: the noise-free ideal, the noisy one they submit, and the
drafts an autosave would store on the way."""

from __future__ import annotations

import math

import numpy as np

from sim_scenes.dataset import Placement
from sim_scenes.schema import Scene
from sim_scenes.simulated.footprints import is_round, settle
from sim_scenes.simulated.lines import lines_layout
from sim_scenes.simulated.profiles import Profile
from sim_scenes.simulated.rows import rows_layout
from sim_scenes.simulated.rules import RoleLayout, match_roles

DRAFTS_PER_SCENE = 2


def _real_layout(profile: Profile, scene: Scene) -> dict[str, tuple[float, float, float]]:
    matched = match_roles(scene)
    layout = RoleLayout(profile, scene, matched)
    poses: dict[str, tuple[float, float, float]] = {}
    for oid, (rule_set, role) in matched.items():
        u, y = layout.place(rule_set, role)
        poses[oid] = (profile.hand_sign * u, y, layout.yaw(role))
    rest = [o for o in scene.objects if o.id not in matched]
    poses.update(rows_layout(profile, scene.surface, rest))
    return poses


def _placements(scene: Scene, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> list[Placement]:
    wrapped = (yaw + math.pi) % (2 * math.pi) - math.pi  # (-pi, pi]
    wrapped = np.where(wrapped == -math.pi, math.pi, wrapped)
    return [
        Placement(object=o.id, x=float(a), y=float(b), z=0.0, yaw=float(c), placed=True)
        for o, a, b, c in zip(scene.objects, x, y, wrapped)
    ]


def _ideal_arrays(profile: Profile, scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    poses = lines_layout(profile, scene) if scene.kind == "abstract" else _real_layout(profile, scene)
    x, y, yaw = (np.array([poses[o.id][k] for o in scene.objects]) for k in range(3))
    x, y = settle(scene.objects, x, y, yaw, scene.surface)
    return x, y, yaw


def ideal_arrangement(profile: Profile, scene: Scene) -> list[Placement]:
    """The noise-free arrangement this person finds tidy: every object of the scene (held-out
    ones included) placed, inside the surface and not overlapping. Works for any scene: known
    objects follow the dining/office rules, abstract scenes the line rule, anything else the
    generic row rule."""
    return _placements(scene, *_ideal_arrays(profile, scene))


def noisy_arrangement(profile: Profile, scene: Scene, rng: np.random.Generator) -> list[Placement]:
    """What this person submits: the ideal plus Gaussian placement noise (sd `noise_sigma` per
    axis; yaw noise for non-round objects), made physically plausible again by `settle`."""
    x, y, yaw = _ideal_arrays(profile, scene)
    n = len(scene.objects)
    x = x + rng.normal(0.0, profile.noise_sigma, n)
    y = y + rng.normal(0.0, profile.noise_sigma, n)
    turn = rng.normal(0.0, profile.yaw_sigma, n)
    round_mask = np.array([is_round(o) for o in scene.objects])
    yaw = yaw + np.where(round_mask, 0.0, turn)
    x, y = settle(scene.objects, x, y, yaw, scene.surface)
    return _placements(scene, x, y, yaw)


def draft_steps(final: list[Placement], steps: int = DRAFTS_PER_SCENE) -> list[list[Placement]]:
    """Intermediate saves on the way to `final`, like a browser's autosave: draft k has the
    first k/(steps+1) of the objects placed where they end up; the rest wait in the inventory."""
    drafts = []
    for k in range(1, steps + 1):
        count = max(1, (len(final) * k) // (steps + 1))
        drafts.append([pl if i < count else pl.model_copy(update={"placed": False}) for i, pl in enumerate(final)])
    return drafts
