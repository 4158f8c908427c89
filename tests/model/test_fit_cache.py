"""The latent fit's caches (model/checkpoint.py FitCache): a cached fit or grid decode gives what
the fit without caches gives, a change of weights empties them, and they stay within their bounds."""

from __future__ import annotations

import torch

from model import checkpoint
from model.checkpoint import LRU, TrainedNeatNet, WordVectorStore
from model.data import Normaliser
from model.neatnet import SceneGraphs, adam
from model.trainer import flat_parameters
from tests.model.test_neatnet import eval_model, graphs, objects


def trained(seed: int = 0) -> TrainedNeatNet:
    torch.manual_seed(seed)
    model = eval_model(latent_fit_steps=5, fit_offset=True)
    if seed:
        model.load_state_dict({k: torch.randn_like(v) * 0.3 for k, v in model.state_dict().items()})
    return TrainedNeatNet(model, Normaliser(), WordVectorStore("unused"))


def uncached(net: TrainedNeatNet, g: SceneGraphs) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """u, offsets and squared residuals by the fit alone: every grid point decoded, nothing cached."""
    table, model = objects(), net.model
    with torch.no_grad():
        mu, _ = model.user_vectors(table, g)
    u = model.fit_user_vectors(table, g, mu, net.config.latent_fit_steps)
    with torch.no_grad():
        pred = model.decode_examples(model.node_semantics(table, g.node_object), g, u.unsqueeze(0))[0]
        return u, model.example_offsets(pred, g)[:, 0, :2], model.example_residuals(pred, g)


def assert_same(got: tuple[torch.Tensor, ...], expected: tuple[torch.Tensor, ...]) -> None:
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        assert a.shape == b.shape
        assert torch.allclose(a, b, atol=1e-6, rtol=0), (a - b).abs().max()


def test_a_cached_fit_equals_the_fit_without_caches():
    net = trained()
    g = graphs([[0, 1, 2], [1, 2, 3], [0, 3]], [0, 0, 1])
    expected = uncached(net, g)
    assert_same(net._infer_users(objects(), g), expected)  # miss: grid decoded and cached
    assert len(net._fits.fits) == 2 and len(net._fits.grids) == 3
    assert_same(net._infer_users(objects(), g), expected)  # hit
    # user 1's examples again, now as the first of a batch with a new user: the cached fit, the new one fitted
    mixed = graphs([[0, 3], [0, 1, 2], [1, 2, 3]], [0, 1, 1], seed=0)
    mixed.pos[0, :2] = g.pos[2, :2]
    u, offsets, squared = net._infer_users(objects(), mixed)
    assert_same((u[:1], offsets[:1], squared[:1]), (expected[0][1:], expected[1][2:], expected[2][2:]))
    assert_same((u, offsets, squared), uncached(net, mixed))


def test_the_grid_decodes_do_not_depend_on_the_positions():
    """Other positions of the same objects: the cached grid decodes serve, the fit is the uncached one."""
    net = trained()
    net._infer_users(objects(), graphs([[0, 1, 2]], [0], seed=1))
    moved = graphs([[0, 1, 2]], [0], seed=2)
    assert_same(net._infer_users(objects(), moved), uncached(net, moved))
    assert len(net._fits.grids) == 1 and len(net._fits.fits) == 2


def test_new_weights_do_not_reuse_the_old_fits():
    net, other = trained(), trained(seed=1)
    g = graphs([[0, 1, 2], [1, 2, 3]], [0, 1])
    before = net._infer_users(objects(), g)
    net.model.load_state_dict(other.model.state_dict())  # a swap of weights in place (the same object)
    after = net._infer_users(objects(), g)
    assert_same(after, uncached(other, g))
    assert not torch.allclose(before[0], after[0])


def test_the_caches_keep_their_bounds(monkeypatch):
    monkeypatch.setattr(checkpoint, "FIT_CACHE_USERS", 2)
    net = trained()
    for seed in range(4):
        net._infer_users(objects(), graphs([[0, 1, 2]], [0], seed=seed))
    assert len(net._fits.fits) == 2
    lru = LRU(2)
    lru.put("a", 1), lru.put("b", 2), lru.get("a"), lru.put("c", 3)
    assert (lru.get("a"), lru.get("b"), lru.get("c")) == (1, None, 3)  # the least recently used went


def test_written_out_adam_equals_torch_adam():
    target = torch.tensor([[0.3, -1.2], [2.0, 0.5]])

    def gradient(x: torch.Tensor) -> torch.Tensor:
        return torch.autograd.grad(((x - target) ** 4).sum(), x)[0]

    start = torch.tensor([[1.0, 1.0], [-1.0, 0.2]])
    x = start.clone().requires_grad_(True)
    optimiser = torch.optim.Adam([x], lr=0.05)
    for _ in range(7):
        x.grad = gradient(x)
        optimiser.step()
    assert torch.equal(adam(start.clone().requires_grad_(True), gradient, 7, 0.05), x)


def test_a_training_step_on_flat_parameters_empties_the_caches():
    """Training moves the weights in place through one flat tensor (no version counter of the
    parameters sees it): the fit after a step is the new weights' fit."""

    net = trained()
    flat = flat_parameters(net.model)
    g = graphs([[0, 1, 2], [1, 2, 3]], [0, 1])
    before = net._infer_users(objects(), g)
    with torch.no_grad():
        flat.add_(torch.randn_like(flat) * 0.3)
    after = net._infer_users(objects(), g)
    assert_same(after, uncached(net, g))
    assert not torch.allclose(before[0], after[0])
