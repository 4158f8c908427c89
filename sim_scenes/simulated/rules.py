"""Real scenes' relational layout rules: the dining and office rule sets, which object takes which
role, and where each role goes for one person (in dominant-side coordinates u = x * hand_sign)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_scenes.schema import Scene, SceneObject
from sim_scenes.simulated.footprints import MIN_EDGE_MARGIN, half_extents
from sim_scenes.simulated.profiles import Profile


@dataclass(frozen=True)
class Role:
    """Where one kind of object goes, for a right-handed person (+u = dominant side).

    x: "centre" | "dominant_edge" | "nondominant_edge" | "dominant_of:ROLE" | "nondominant_of:ROLE" | "at:ROLE"
    y: "front_edge" | "back_edge" | "behind:ROLE" | "front_of:ROLE" | "at:ROLE"
    yaw: "fixed" (0) | "handle" (local +x, where handles and lamp arms point, towards the
    dominant side: yaw 0 for right-handers, pi for left-handers).
    A reference to a role that is absent from the scene is replaced by that role's own rule.
    """

    name: str
    words: frozenset[str]
    builders: frozenset[str]
    x: str
    y: str
    yaw: str = "fixed"


def _role(name: str, words: str, builders: str, x: str, y: str, yaw: str = "fixed") -> Role:
    return Role(name, frozenset(words.split()), frozenset(builders.split()), x, y, yaw)


@dataclass(frozen=True)
class RuleSet:
    """Rules for one kind of scene; active in a scene containing an object of the `root` role."""

    name: str
    root: str
    roles: tuple[Role, ...]


DINING = RuleSet(
    "dining",
    root="plate",
    roles=(
        _role("plate", "plate", "plate", "centre", "front_edge"),
        _role("fork", "fork", "fork", "nondominant_of:plate", "at:plate"),
        _role("napkin", "napkin serviette", "napkin", "nondominant_of:fork", "at:plate"),
        _role("knife", "knife", "knife", "dominant_of:plate", "at:plate"),
        _role("spoon", "spoon", "spoon", "dominant_of:knife", "at:plate"),
        _role("glass", "glass", "glass", "at:knife", "behind:plate"),
        _role("cup", "cup teacup", "cup", "dominant_of:glass", "behind:plate", yaw="handle"),
        _role("bowl", "bowl", "bowl", "at:plate", "behind:plate"),
        _role("salt", "salt", "", "nondominant_of:bowl", "behind:plate"),
        _role("pepper", "pepper", "", "nondominant_of:salt", "behind:plate"),
    ),
)

OFFICE = RuleSet(
    "office",
    root="keyboard",
    roles=(
        # listed before "computer" so that "laptop computer", "computer mouse" and
        # "computer monitor" find their own role first
        # a laptop on a desk that has a keyboard, mouse and monitor is used as a second screen: it
        # stands in the screen row, level with the monitor, on the side away from the mouse hand
        # (by its function and its size - too large for the keyboard row - not by any model)
        _role("laptop", "laptop notebook", "laptop", "nondominant_of:monitor", "at:monitor"),
        _role("mouse", "mouse", "mouse", "dominant_of:keyboard", "at:keyboard"),
        _role("monitor", "monitor screen display", "monitor", "at:keyboard", "behind:keyboard"),
        _role("keyboard", "keyboard", "keyboard", "centre", "front_edge"),
        _role("computer", "computer tower pc", "desktop_tower", "dominant_edge", "back_edge"),
        _role("lamp", "lamp", "lamp", "nondominant_edge", "back_edge", yaw="handle"),
        _role("notepad", "notepad notebook pad", "notepad", "dominant_of:mouse", "at:keyboard"),
        _role("pen", "pen", "pen", "dominant_of:notepad", "at:keyboard"),
        _role("pencil", "pencil", "pencil", "dominant_of:pen", "at:keyboard"),
        _role("mug", "mug", "mug", "dominant_of:monitor", "at:monitor", yaw="handle"),
        _role("books", "books book", "books", "nondominant_of:monitor", "back_edge"),
    ),
)

RULE_SETS = (DINING, OFFICE)


def name_words(obj: SceneObject) -> set[str]:
    return set(obj.name.lower().split())


def match_roles(scene: Scene) -> dict[str, tuple[RuleSet, Role]]:
    """Object id -> (rule set, role) for every object a rule set knows; the rest are laid out
    by the generic row rule. A builder match wins over a name-word match; each role takes at
    most one object (a second mug goes to the rows)."""
    assigned: dict[str, tuple[RuleSet, Role]] = {}
    taken: set[tuple[str, str]] = set()
    for by_builder in (True, False):
        for rule_set in RULE_SETS:
            for role in rule_set.roles:
                for obj in scene.objects:
                    if obj.id in assigned or (rule_set.name, role.name) in taken:
                        continue
                    hit = obj.mesh.builder in role.builders if by_builder else bool(name_words(obj) & role.words)
                    if hit:
                        assigned[obj.id] = (rule_set, role)
                        taken.add((rule_set.name, role.name))
    active = {rs.name for rs, role in assigned.values() if role.name == rs.root}
    return {oid: (rs, role) for oid, (rs, role) in assigned.items() if rs.name in active}


class RoleLayout:
    """Evaluates the relational rules of the matched objects of one scene for one profile."""

    def __init__(self, profile: Profile, scene: Scene, matched: dict[str, tuple[RuleSet, Role]]) -> None:
        self.p, self.scene = profile, scene
        self.by_role = {(rs.name, role.name): scene.object(oid) for oid, (rs, role) in matched.items()}
        self.all_roles = {(rs.name, r.name): r for rs in RULE_SETS for r in rs.roles}
        self.u: dict[str, float] = {}
        self.y: dict[str, float] = {}

    def yaw(self, role: Role) -> float:
        return 0.0 if role.yaw == "fixed" or self.p.hand_sign > 0 else math.pi

    def _ext(self, obj: SceneObject, role: Role) -> tuple[float, float]:
        return half_extents(obj, self.yaw(role))

    def place(self, rule_set: RuleSet, role: Role) -> tuple[float, float]:
        obj = self.by_role[(rule_set.name, role.name)]
        if obj.id not in self.u:
            hu, hy = self._ext(obj, role)
            self.u[obj.id] = self._u(rule_set, role.x, hu)
            self.y[obj.id] = self._y(rule_set, role.y, hy)
        return self.u[obj.id], self.y[obj.id]

    def _ref(self, rule_set: RuleSet, spec: str) -> tuple[SceneObject | None, Role]:
        role = self.all_roles[(rule_set.name, spec.split(":", 1)[1])]
        return self.by_role.get((rule_set.name, role.name)), role

    def _u(self, rule_set: RuleSet, spec: str, hu: float) -> float:
        p, half_w = self.p, self.scene.surface.width / 2
        if spec == "centre":
            return p.hand_sign * p.offset[0]
        if spec == "dominant_edge":
            return half_w - p.edge_margin - hu
        if spec == "nondominant_edge":
            return -(half_w - p.edge_margin - hu)
        ref, ref_role = self._ref(rule_set, spec)
        if ref is None:  # absent: take the missing object's place
            return self._u(rule_set, ref_role.x, hu)
        ref_u, _ = self.place(rule_set, ref_role)
        ref_hu = self._ext(ref, ref_role)[0]
        kind = spec.split(":", 1)[0]
        if kind == "at":
            return ref_u
        step = ref_hu + p.gap + hu
        return ref_u + step if kind == "dominant_of" else ref_u - step

    def _y(self, rule_set: RuleSet, spec: str, hy: float) -> float:
        p, half_d = self.p, self.scene.surface.depth / 2
        if spec == "front_edge":
            return -half_d + max(p.edge_margin + p.offset[1], MIN_EDGE_MARGIN) + hy
        if spec == "back_edge":
            return half_d - p.edge_margin - hy
        ref, ref_role = self._ref(rule_set, spec)
        if ref is None:
            return self._y(rule_set, ref_role.y, hy)
        _, ref_y = self.place(rule_set, ref_role)
        ref_hy = self._ext(ref, ref_role)[1]
        kind = spec.split(":", 1)[0]
        if kind == "at":
            return ref_y
        step = ref_hy + p.gap + hy
        return ref_y + step if kind == "behind" else ref_y - step
