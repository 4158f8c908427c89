"""Pose-Graph baseline: recovers a two-mode displacement and solves to a tidy arrangement."""

from __future__ import annotations

import numpy as np
from scipy.stats import multivariate_normal

from model.methods import Pose, Target, TrainingData, UserExamples, get_method
from model.methods.pose_graph import GaussianMixture2D, fit_mixture, learn_pose_graph
from sim_scenes.schema import Mesh, Scene, SceneObject, Surface

CUP_MODES = np.array([[0.2, 0.1], [-0.2, 0.1]])  # right- and left-handed users


def two_mode_arrangements(n: int = 60, seed: int = 0) -> list[dict[str, Pose]]:
    rng = np.random.default_rng(seed)
    out = []
    for u in range(n):
        plate = rng.normal([0.0, -0.1], 0.005)
        cup = plate + CUP_MODES[u % 2] + rng.normal(0, 0.005, 2)
        fork = plate + np.array([-0.15, 0.0]) + rng.normal(0, 0.003, 2)
        out.append({"plate": Pose(*plate), "cup": Pose(*cup), "fork": Pose(*fork)})
    return out


def test_mixture_fit_by_bic_finds_both_modes():
    arrangements = two_mode_arrangements()
    displacements = np.array([[a["cup"].x - a["plate"].x, a["cup"].y - a["plate"].y] for a in arrangements])
    mixture = fit_mixture(displacements)
    assert len(mixture.weights) == 2
    found = mixture.means[np.argsort(mixture.means[:, 0])]
    np.testing.assert_allclose(found, CUP_MODES[::-1], atol=0.005)
    np.testing.assert_allclose(mixture.weights, [0.5, 0.5], atol=0.05)
    # a single tight cluster needs one component
    assert len(fit_mixture(displacements[::2]).weights) == 1


def test_mixture_log_likelihood_matches_scipy():
    mixture = GaussianMixture2D([0.3, 0.7], [[0, 0], [1, 1]], [np.eye(2) * 0.1, [[0.2, 0.05], [0.05, 0.1]]])
    z = np.array([[0.1, -0.2], [0.9, 1.2]])
    expected = np.log(
        0.3 * multivariate_normal([0, 0], np.eye(2) * 0.1).pdf(z)
        + 0.7 * multivariate_normal([1, 1], [[0.2, 0.05], [0.05, 0.1]]).pdf(z)
    )
    np.testing.assert_allclose(mixture.log_likelihood(z), expected)


def test_spanning_tree_prefers_the_strict_edges_and_roots_at_the_steadiest_object():
    graph = learn_pose_graph(two_mode_arrangements(), ["plate", "cup", "fork"])
    root, tree = graph.spanning_tree()
    names = [(graph.object_ids[p], graph.object_ids[c]) for p, c in tree]
    assert graph.object_ids[root] == "plate"
    # plate-fork (one tight mode) is stricter than plate-cup or fork-cup (two modes): added first
    assert names[0] == ("plate", "fork")
    assert {c for _, c in names} == {"fork", "cup"}


def test_solution_puts_the_cup_in_one_of_the_two_modes_not_between_them():
    graph = learn_pose_graph(two_mode_arrangements(), ["plate", "cup", "fork"])
    best, stats = graph.solve(population=1000, seed=0)
    plate, cup, fork = best
    offset = cup - plate
    assert np.min(np.linalg.norm(CUP_MODES - offset, axis=1)) < 0.01
    np.testing.assert_allclose(fork - plate, [-0.15, 0.0], atol=0.01)
    np.testing.assert_allclose(plate, [0.0, -0.1], atol=0.005)  # the root sits at its mean position
    # the mean arrangement puts the cup between the modes: much costlier than the solution
    assert stats["best_cost"] < graph.cost(graph.mean_positions[None])[0] - 10


def test_resampling_happens_when_weights_degenerate():
    graph = learn_pose_graph(two_mode_arrangements(), ["plate", "cup", "fork"])
    _, stats = graph.solve(population=200, seed=1, resample_threshold=1.0)  # always below threshold
    assert stats["resamples"] == 2
    _, stats = graph.solve(population=200, seed=1, resample_threshold=0.0)
    assert stats["resamples"] == 0


def test_pose_graph_method_is_the_same_for_every_user():
    objects = [
        SceneObject(id=o, name=o, label=o, mesh=Mesh(builder="box"), size=(0.1, 0.1, 0.1)) for o in ("plate", "cup", "fork")
    ]
    scene = Scene(id="dining", title="d", kind="real", instructions="", surface=Surface(width=1, depth=0.6), objects=objects)
    users = [UserExamples(f"u{i}", {"dining": a}) for i, a in enumerate(two_mode_arrangements())]
    method = get_method("Pose-Graph", population=500)
    method.fit(TrainingData({"dining": scene}, users))
    target = Target(scene, ["cup", "fork"])
    a = method.predict(users[0], target)
    b = method.predict(users[1], target)
    assert a == b and set(a) == {"cup", "fork"}
