"""The Pose-Graph baseline (paper appendix "Pose Graph Baseline"): tidy, but not personalised.

Learning (per scene): for every object pair (i, j) the displacements x_j - x_i over the training
arrangements are fitted with a Gaussian mixture by EM (scikit-learn), the number of components
chosen by BIC. The cost of an arrangement is the summed negative log-likelihood of all pairwise
displacements (the paper's eq. for C).

Solving: a spanning tree that prioritises the lowest-BIC ("strictest") edges (a minimum spanning
tree over the edges' BIC) fixes the order objects are placed in. The root goes to its mean absolute
position (the object with the least spread in the training data, so the arrangement is anchored
where people put things). A population of candidate arrangements (1000) is grown one object at a
time: each candidate samples the new object's displacement from its tree edge's mixture; candidates
are weighted by the likelihood of all edges placed so far and resampled (systematic) when the
effective sample size falls below a threshold. The candidate with the lowest total cost wins.
Everything is vectorised over candidates (numpy arrays of shape (population, ...)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits  # scikit-learn's own dependency, light to import

from model.methods.base import (
    Method,
    NotApplicable,
    Pose,
    Target,
    TrainingData,
    UserExamples,
    circular_mean,
    register,
)

LOG_2PI = math.log(2 * math.pi)


@dataclass
class GaussianMixture2D:
    """Plain-data Gaussian mixture over 2-d displacements, evaluated and sampled vectorised."""

    weights: np.ndarray  # (K,)
    means: np.ndarray  # (K, 2)
    covariances: np.ndarray  # (K, 2, 2)
    bic: float = 0.0

    def __post_init__(self) -> None:
        self.weights = np.asarray(self.weights, dtype=float)
        self.means = np.asarray(self.means, dtype=float).reshape(-1, 2)
        self.covariances = np.asarray(self.covariances, dtype=float).reshape(-1, 2, 2)
        self._precisions = np.linalg.inv(self.covariances)
        self._log_norm = np.log(self.weights) - LOG_2PI - 0.5 * np.linalg.slogdet(self.covariances)[1]
        self._cholesky = np.linalg.cholesky(self.covariances)

    def log_likelihood(self, z: np.ndarray) -> np.ndarray:
        """log p(z) for z of shape (..., 2)."""
        diff = z[..., None, :] - self.means  # (..., K, 2)
        mahalanobis = np.einsum("...ki,kij,...kj->...k", diff, self._precisions, diff)
        per_component = self._log_norm - 0.5 * mahalanobis
        peak = per_component.max(axis=-1, keepdims=True)
        return (peak + np.log(np.exp(per_component - peak).sum(axis=-1, keepdims=True)))[..., 0]

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        components = rng.choice(len(self.weights), size=n, p=self.weights / self.weights.sum())
        noise = rng.standard_normal((n, 2))
        return self.means[components] + np.einsum("nij,nj->ni", self._cholesky[components], noise)

    def to_dict(self) -> dict[str, Any]:
        return {
            "weights": self.weights.tolist(),
            "means": self.means.tolist(),
            "covariances": self.covariances.tolist(),
            "bic": self.bic,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GaussianMixture2D:
        return cls(d["weights"], d["means"], d["covariances"], d["bic"])


def fit_mixture(displacements: np.ndarray, max_components: int = 3, reg_covar: float = 1e-6, seed: int = 0) -> GaussianMixture2D:
    """EM fits with 1..max_components components; the lowest BIC wins."""
    from sklearn.mixture import GaussianMixture  # noqa: PLC0415 scikit-learn only where it fits

    best: GaussianMixture2D | None = None
    # A component needs a few points to have a meaningful covariance.
    largest = max(1, min(max_components, len(displacements) // 3))
    for k in range(1, largest + 1):
        gmm = GaussianMixture(k, covariance_type="full", reg_covar=reg_covar, random_state=seed, n_init=2)
        # One BLAS thread: these fits are tiny, and threads oversubscribe a shared machine (8x slower).
        with threadpool_limits(1):
            gmm.fit(displacements)
        bic = float(gmm.bic(displacements))
        if best is None or bic < best.bic:
            best = GaussianMixture2D(gmm.weights_, gmm.means_, gmm.covariances_, bic)
    assert best is not None
    return best


@dataclass
class PoseGraph:
    """The learned graph of one scene: mixtures on edges (i < j: displacement x_j - x_i)."""

    object_ids: list[str]
    edges: dict[tuple[int, int], GaussianMixture2D]
    mean_positions: np.ndarray  # (n, 2)
    position_spread: np.ndarray  # (n,) trace of the absolute-position covariance
    mean_yaws: np.ndarray  # (n,)

    def spanning_tree(self) -> tuple[int, list[tuple[int, int]]]:
        """(root, [(parent, child), ...] in placement order): Prim's algorithm from the root,
        always adding the lowest-BIC edge to the tree; objects no edge reaches hang off the root
        (their candidates then keep the mean position)."""
        n = len(self.object_ids)
        root = int(np.argmin(self.position_spread))
        bic = np.full((n, n), np.inf)
        for (i, j), mixture in self.edges.items():
            bic[i, j] = bic[j, i] = mixture.bic
        in_tree = np.zeros(n, dtype=bool)
        in_tree[root] = True
        order: list[tuple[int, int]] = []
        for _ in range(n - 1):
            candidates = np.where(in_tree[:, None] & ~in_tree[None, :], bic, np.inf)
            best = np.unravel_index(np.argmin(candidates), candidates.shape)
            parent, child = int(best[0]), int(best[1])
            if not np.isfinite(candidates[parent, child]):
                child = int(np.flatnonzero(~in_tree)[0])
                parent = root
            in_tree[child] = True
            order.append((parent, child))
        return root, order

    def edge_log_likelihood(self, positions: np.ndarray, a: int, b: int) -> np.ndarray:
        """log p of the displacement between objects a and b in every candidate (P,)."""
        i, j = min(a, b), max(a, b)
        mixture = self.edges.get((i, j))
        if mixture is None:
            return np.zeros(positions.shape[0])
        return mixture.log_likelihood(positions[:, j] - positions[:, i])

    def cost(self, positions: np.ndarray) -> np.ndarray:
        """The paper's global cost C for candidates (P, n, 2) -> (P,)."""
        total = np.zeros(positions.shape[0])
        for i, j in self.edges:
            total -= self.edge_log_likelihood(positions, i, j)
        return total

    def solve(self, population: int = 1000, seed: int = 0, resample_threshold: float = 0.5) -> tuple[np.ndarray, dict[str, Any]]:
        """Sampling & scoring. Returns the best arrangement (n, 2) and solver statistics."""
        rng = np.random.default_rng(seed)
        n = len(self.object_ids)
        root, tree = self.spanning_tree()
        positions = np.tile(self.mean_positions, (population, 1, 1))  # (P, n, 2)
        placed = [root]
        log_weights = np.zeros(population)
        resamples = 0
        for parent, child in tree:
            mixture = self.edges.get((min(parent, child), max(parent, child)))
            if mixture is not None:
                # Stored displacement is x_j - x_i for i < j: flip it when the tree edge runs j -> i.
                sign = 1.0 if parent < child else -1.0
                positions[:, child] = positions[:, parent] + sign * mixture.sample(population, rng)
            for other in placed:
                log_weights += self.edge_log_likelihood(positions, other, child)
            placed.append(child)
            weights = np.exp(log_weights - log_weights.max())
            weights /= weights.sum()
            effective = 1.0 / np.square(weights).sum()
            if effective < resample_threshold * population:
                chosen = _systematic_resample(weights, rng)
                positions, log_weights = positions[chosen], np.zeros(population)
                resamples += 1
        costs = self.cost(positions)
        best = int(np.argmin(costs))
        stats = {
            "root": self.object_ids[root],
            "tree": [(self.object_ids[p], self.object_ids[c]) for p, c in tree],
            "resamples": resamples,
            "best_cost": float(costs[best]),
            "objects": n,
        }
        return positions[best], stats

    def to_dict(self) -> dict[str, Any]:
        return {
            "object_ids": self.object_ids,
            "edges": [[i, j, m.to_dict()] for (i, j), m in self.edges.items()],
            "mean_positions": self.mean_positions.tolist(),
            "position_spread": self.position_spread.tolist(),
            "mean_yaws": self.mean_yaws.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PoseGraph:
        return cls(
            list(d["object_ids"]),
            {(int(i), int(j)): GaussianMixture2D.from_dict(m) for i, j, m in d["edges"]},
            np.asarray(d["mean_positions"], dtype=float).reshape(-1, 2),
            np.asarray(d["position_spread"], dtype=float),
            np.asarray(d["mean_yaws"], dtype=float),
        )


def _systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    n = len(weights)
    points = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(np.cumsum(weights), points), n - 1)


def learn_pose_graph(
    arrangements: list[dict[str, Pose]], object_ids: list[str], max_components: int = 3, seed: int = 0
) -> PoseGraph:
    """Fit one scene's pose graph from training arrangements (objects a user did not place are
    skipped pairwise). Objects nobody placed are left out of the graph."""
    ids = [o for o in object_ids if any(o in a for a in arrangements)]
    if not ids:
        raise ValueError("no training arrangement places any of the objects")
    xy = np.full((len(arrangements), len(ids), 2), np.nan)
    yaw = np.full((len(arrangements), len(ids)), np.nan)
    for u, arrangement in enumerate(arrangements):
        for k, object_id in enumerate(ids):
            if (p := arrangement.get(object_id)) is not None:
                xy[u, k], yaw[u, k] = (p.x, p.y), p.yaw
    edges = {}
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            displacements = xy[:, j] - xy[:, i]
            displacements = displacements[~np.isnan(displacements).any(axis=1)]
            if len(displacements) >= 2:
                edges[(i, j)] = fit_mixture(displacements, max_components, seed=seed)
    spread = np.array([np.nansum(np.nanvar(xy[:, k], axis=0)) for k in range(len(ids))])
    yaws = np.array([circular_mean(yaw[~np.isnan(yaw[:, k]), k]) for k in range(len(ids))])
    return PoseGraph(ids, edges, np.nanmean(xy, axis=0), spread, yaws)


@register("Pose-Graph")
class PoseGraphMethod(Method):
    """Per scene: learn the pose graph from the training users; predict its solved arrangement
    (identical for every user: not personalised)."""

    def __init__(self, population: int = 1000, max_components: int = 3, seed: int = 0) -> None:
        self.population, self.max_components, self.seed = population, max_components, seed
        self.graphs: dict[str, PoseGraph] = {}
        self._solutions: dict[str, dict[str, Pose]] = {}

    def config(self) -> dict[str, Any]:
        return {"population": self.population, "max_components": self.max_components, "seed": self.seed}

    def fit(self, train: TrainingData) -> None:
        self.graphs, self._solutions = {}, {}
        for scene_id, scene in train.scenes.items():
            arrangements = [u.arrangements[scene_id] for u in train.users_with(scene_id)]
            if arrangements:
                self.graphs[scene_id] = learn_pose_graph(arrangements, scene.object_ids, self.max_components, self.seed)

    def solution(self, scene_id: str) -> dict[str, Pose]:
        if scene_id not in self._solutions:
            graph = self.graphs[scene_id]
            xy, _ = graph.solve(self.population, self.seed)
            self._solutions[scene_id] = {
                o: Pose(float(xy[k, 0]), float(xy[k, 1]), float(graph.mean_yaws[k])) for k, o in enumerate(graph.object_ids)
            }
        return self._solutions[scene_id]

    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        if target.scene.id not in self.graphs:
            raise NotApplicable(f"no pose graph for scene {target.scene.id!r}")
        solved = self.solution(target.scene.id)
        asked = target.object_ids
        missing = [o for o in asked if o not in solved]
        if missing:
            raise NotApplicable(f"{missing} never placed in training")
        return {o: solved[o] for o in asked}

    def state_dict(self) -> dict[str, Any]:
        return {"graphs": {sid: g.to_dict() for sid, g in self.graphs.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.graphs = {sid: PoseGraph.from_dict(d) for sid, d in state["graphs"].items()}
        self._solutions = {}
