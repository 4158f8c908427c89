"""NeatNet's network on tiny hand-built graphs: shapes, per-user averaging over scenes, masking,
batching, the fast training-batch path and the flat-parameter SGD step."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from model.checkpoint import TrainedNeatNet, WordVectorStore, predict_positions
from model.data import Normaliser, ObjectIndex, Target, build_training_tensors, training_positions
from model.neatnet import NeatNet, NeatNetConfig, ObjectTable, SceneGraphs, attention_bias, dense_gat, fully_connected, prepare
from model.train import dataset_objects
from model.trainer import Trainer
from sim_scenes.catalog import get_scene
from sim_scenes.simulated import simulate_dataset
from tests.model.conftest import make_toy_dataset

P = 4  # x, y, sin, cos


def small_config(**changes) -> NeatNetConfig:
    return NeatNetConfig.preset("real", word_dim=3, **changes)


def objects(n: int = 4) -> ObjectTable:
    """n real objects with distinct 3-d "word vectors" and one abstract object (features)."""
    torch.manual_seed(1)
    words = torch.randn(n + 1, 3)
    words[n] = 0
    features = torch.zeros(n + 1, NeatNetConfig().feature_dim)
    features[n, 0] = 1.0
    is_real = torch.tensor([True] * n + [False])
    return ObjectTable(words, features, is_real)


def graphs(
    scenes: list[list[int]], users: list[int], hidden: dict[tuple[int, int], bool] | None = None, seed: int = 0
) -> SceneGraphs:
    """Scenes given as object-row lists (padded to the longest), positions random but fixed by
    `seed`; hidden[(scene, node)] = True masks that node from the encoder."""
    gen = torch.Generator().manual_seed(seed)
    n = max(len(s) for s in scenes)
    node_object = torch.zeros(len(scenes), n, dtype=torch.long)
    present = torch.zeros(len(scenes), n, dtype=torch.bool)
    for k, rows in enumerate(scenes):
        node_object[k, : len(rows)] = torch.tensor(rows)
        present[k, : len(rows)] = True
    pos = torch.randn(len(scenes), n, P, generator=gen) * present.unsqueeze(2)
    visible = present.clone()
    for (k, i), is_hidden in (hidden or {}).items():
        visible[k, i] = not is_hidden
    return SceneGraphs(node_object, pos, present, visible, torch.tensor(users), max(users) + 1)


def scene_of(g: SceneGraphs, k: int) -> SceneGraphs:
    """Scene k of a batch as a batch of its own (one user)."""
    rows = slice(k, k + 1)
    return SceneGraphs(g.node_object[rows], g.pos[rows], g.present[rows], g.visible[rows], torch.tensor([0]), 1)


def eval_model(**changes) -> NeatNet:
    torch.manual_seed(0)
    return NeatNet(small_config(**changes)).eval()


def test_shapes():
    model = eval_model(latent_dim=3)
    g = graphs([[0, 1, 2], [1, 3], [0, 2, 3, 1]], users=[0, 0, 1])
    pred, loss = model(objects(), g, g.pos)
    assert pred.shape == (3, 4, P) and loss.shape == ()
    mu, logvar = model.user_vectors(objects(), g)
    assert mu.shape == logvar.shape == (2, 3)
    assert model(objects(), g)[1] is None


def test_user_vector_is_the_mean_over_the_users_scenes():
    # with the preference extractor replaced by the identity, mu is (the first half of) the
    # averaged graph encoding, so the per-user mean can be read off directly
    model = eval_model(graph_dim=4, latent_dim=2)
    model.extractor = nn.Identity()
    table = objects()
    a, b = [0, 1, 2], [3, 1]
    two = graphs([a, b], users=[0, 0])
    both = model.user_vectors(table, two)[0]
    only_a, only_b = (model.user_vectors(table, scene_of(two, k))[0] for k in (0, 1))
    torch.testing.assert_close(both, (only_a + only_b) / 2)
    # the sum pool inside a scene: a scene's encoding is the sum over its nodes' encodings
    # (a scene with no visible node is left out of the average rather than counted as zero)
    empty = graphs([a, b], users=[0, 0], hidden={(1, 0): True, (1, 1): True})
    torch.testing.assert_close(model.user_vectors(table, empty)[0], only_a)


def test_masked_node_is_absent_from_the_encoder_but_decoded():
    model = eval_model()
    table = objects()
    masked = graphs([[0, 1, 2]], users=[0], hidden={(0, 2): True})
    without = SceneGraphs(
        masked.node_object[:, :2], masked.pos[:, :2], masked.present[:, :2], masked.visible[:, :2], masked.scene_user, 1
    )
    moved = copy.copy(masked)
    moved.pos = masked.pos.clone()
    moved.pos[0, 2] += 5.0  # where the masked object "is" must not matter
    mu_masked = model.user_vectors(table, masked)[0]
    torch.testing.assert_close(mu_masked, model.user_vectors(table, without)[0])
    torch.testing.assert_close(mu_masked, model.user_vectors(table, moved)[0])
    pred, _ = model(table, masked)
    assert pred.shape[1] == 3 and torch.isfinite(pred[0, 2]).all()  # the masked node gets a position
    # ... and it is a prediction from the other objects, not a copy of its (hidden) input
    assert not torch.allclose(pred[0, 2], masked.pos[0, 2])


def test_batching_users_equals_one_user_at_a_time():
    model = eval_model()
    table = objects()
    scenes = [[0, 1, 2], [3, 1], [0, 2, 3, 1], [4, 0], [2]]
    users = [0, 0, 1, 2, 2]
    batched = graphs(scenes, users, hidden={(2, 1): True})
    pred, _ = model(table, batched)
    mu, _ = model.user_vectors(table, batched)
    for user in range(3):
        rows = [k for k, u in enumerate(users) if u == user]
        n = max(len(scenes[k]) for k in rows)
        one = SceneGraphs(
            batched.node_object[rows, :n],
            batched.pos[rows, :n],
            batched.present[rows, :n],
            batched.visible[rows, :n],
            torch.zeros(len(rows), dtype=torch.long),
            1,
        )
        pred_one, _ = model(table, one)
        torch.testing.assert_close(pred_one, pred[rows, :n], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(model.user_vectors(table, one)[0][0], mu[user], atol=1e-5, rtol=1e-5)


def test_no_prefs_decodes_without_any_example_scene():
    torch.manual_seed(0)
    model = NeatNet(NeatNetConfig.preset("abstract")).eval()
    trained = TrainedNeatNet(model, Normaliser(), WordVectorStore("unused"))
    scene = get_scene("abstract_1")
    (poses,) = predict_positions(trained, [], [Target(scene)], zero_u=True)  # an empty encoder batch
    assert set(poses) == {o.id for o in scene.objects}
    with pytest.raises(ValueError, match="no placed object"):
        predict_positions(trained, [], [Target(scene)])


def test_padding_does_not_change_a_scene():
    model = eval_model()
    table = objects()
    short = graphs([[0, 1]], users=[0])
    padded = graphs([[0, 1], [2, 3, 0, 1]], users=[0, 1])
    padded.pos[0, :2] = short.pos[0, :2]
    torch.testing.assert_close(model(table, padded)[0][0, :2], model(table, short)[0][0], atol=1e-5, rtol=1e-5)


def test_lean_gat_equals_pyg_dense_gat_conv():
    model = eval_model()
    gat = model.enc_gat
    x = torch.randn(3, 5, gat.in_channels)
    mask = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1], [1, 0, 0, 0, 0]], dtype=torch.bool)

    expected = gat(x, fully_connected(mask), add_loop=False)  # PyG's own forward
    got = dense_gat(gat, None, x.flatten(0, 1), attention_bias(mask)).view(3, 5, -1)
    torch.testing.assert_close(got[mask], expected[mask], atol=1e-5, rtol=1e-5)
    # with the residual (root) weight: PyG's forward + W_r x, the residual inside the same batched product
    with_root = dense_gat(gat, model.enc_root, x.flatten(0, 1), attention_bias(mask)).view(3, 5, -1)
    torch.testing.assert_close(with_root[mask], (expected + model.enc_root(x))[mask], atol=1e-5, rtol=1e-5)


def test_fused_semantic_extractor_equals_one_input_layer_per_kind():
    """One product over [word vector | standardised features | 1 real | 1 abstract] is word_in for a
    real object and feature_in of its standardised features for an abstract one."""
    d = NeatNetConfig().feature_dim
    shift, scale = [0.1 * i for i in range(d)], [0.5 + 0.1 * i for i in range(d)]
    torch.manual_seed(0)
    semantic = NeatNet(small_config(feature_shift=shift, feature_scale=scale)).semantic
    table = objects()
    table.features[: len(table.features) - 1] = torch.rand(len(table.features) - 1, d)  # real objects' features are ignored
    standardised = (table.features - torch.tensor(shift)) / torch.tensor(scale)
    hidden = torch.where(table.is_real.unsqueeze(1), semantic.word_in(table.words), semantic.feature_in(standardised))
    expected = semantic.out(torch.nn.functional.leaky_relu(hidden, 0.2))
    torch.testing.assert_close(semantic(table), expected, atol=1e-6, rtol=1e-5)
    assert semantic.inputs(table).shape == (len(table.words), 3 + d + 2)


def test_loss_is_paper_objective_per_coordinate():
    # loss = (sum of squared errors + beta * sum of users' KL) / number of (x, y) coordinates
    model = eval_model(predict_yaw=False, beta=0.5)
    model.train()
    g = graphs([[0, 1, 2], [3, 1]], users=[0, 1])
    g.pos = g.pos[..., :2].contiguous()
    torch.manual_seed(3)
    pred, loss = model(objects(), g, g.pos)
    torch.manual_seed(3)
    mu, logvar = model.user_vectors(objects(), g)
    kl = NeatNet.kl_loss(mu, logvar).sum()
    sq = ((pred - g.pos) ** 2 * g.present.unsqueeze(2)).sum()
    torch.testing.assert_close(loss, (sq + 0.5 * kl) / (2 * 5))


def dense_slot_loss(trainer, users: torch.Tensor) -> torch.Tensor:
    """The loss of `users` in the layout training used to have: a slot for every (user, trained
    scene), empty where the user did not arrange it, all padded to the largest scene (eval mode:
    u = mu)."""
    data = trainer.data
    k, n = len(data.scene_ids), data.node_object.shape[1]
    rows, counts = data.instances(users)
    slot = torch.repeat_interleave(torch.arange(len(users)), counts) * k + data.instance_scene[rows]
    node_object = torch.zeros(len(users) * k, n, dtype=torch.long)
    pos = torch.zeros(len(users) * k, n, data.pos.shape[2])
    present = torch.zeros(len(users) * k, n, dtype=torch.bool)
    node_object[slot], pos[slot], present[slot] = data.node_object[rows], data.pos[rows], data.present[rows]
    scene_user = torch.arange(len(users)).repeat_interleave(k)
    return trainer.model(trainer.objects, SceneGraphs(node_object, pos, present, present, scene_user, len(users)), pos)[1]


def assert_batches_match_dense_slots(trainer, tolerance: float = 1e-6) -> int:
    """Every batch of an epoch holds exactly its users' arranged scenes, no wider than its largest
    scene, and has the dense-slot layout's loss. Returns the number of scenes dropped as empty."""
    torch.manual_seed(5)
    batches = trainer.epoch_batches()
    torch.manual_seed(5)
    order = torch.randperm(trainer.data.num_users)
    trainer.model.eval()
    b = trainer.config.batch_users
    assert len(batches) == -(-trainer.data.num_users // b)
    for i, (batch, target, weights, kl_weight) in enumerate(batches):
        users = order[i * b : (i + 1) * b]
        rows, _ = trainer.data.instances(users)
        assert batch.shape == (len(rows), int(trainer.data.present[rows].sum(dim=1).max()))
        assert batch.semantic_input.shape[0] == batch.shape[0] * batch.shape[1]  # the batch's nodes, not the catalogue
        with torch.no_grad():
            loss = trainer.model.loss_terms(batch, target, weights, kl_weight)[0]
            reference = dense_slot_loss(trainer, users)
        assert abs(float(loss) - float(reference)) <= tolerance * float(reference)
    return trainer.data.num_users * len(trainer.data.scene_ids) - trainer.data.num_instances


def test_training_batches_hold_only_arranged_scenes():
    """Users who arranged one of the two scenes get one scene graph, not two; the loss is that of
    a slot per (user, scene) padded to the largest scene."""

    dataset = make_toy_dataset(n_users=7)  # dining + abstract_1
    for i, p in enumerate(dataset.participants):
        if i % 3:
            p.arrangements = [p.arrangements[i % 3 - 1]]  # one scene only, either one
    trainer = toy_trainer(
        dataset, scenes=("dining", "abstract_1"), kind="real", position_noise={}, default_position_noise=0.0, observed_input=False
    )
    assert trainer.data.num_instances == 3 * 2 + 4  # users 0, 3, 6 arranged both scenes, the other 4 one
    assert assert_batches_match_dense_slots(trainer) == 4


def test_paper_protocol_batches_have_the_dense_slot_loss():
    """75 simulated participants x the four scenes (everyone arranged every scene): every batch's
    loss is the old layout's to 1e-6."""

    scenes = ("abstract_1", "abstract_2", "dining", "office")
    dataset = simulate_dataset("paper", list(scenes), 75, seed=0)[0]
    # the paper's protocol: nothing observed
    trainer = toy_trainer(
        dataset, scenes=scenes, kind="real", position_noise={}, default_position_noise=0.0, observed_input=False
    )
    assert trainer.data.num_instances == 75 * 4
    assert assert_batches_match_dense_slots(trainer) == 0


def test_training_batch_equals_prepare():
    """The epoch-wide batch builder gives what `prepare` gives for the same users' scene graphs."""

    trainer = toy_trainer(make_toy_dataset(n_users=6))
    torch.manual_seed(5)
    batch, target, weights, kl_weight = trainer.epoch_batches()[1]
    torch.manual_seed(5)
    users = torch.randperm(trainer.data.num_users)[4:]
    node_object, pos, present, scene_user = trainer.data.batch(users)
    n = batch.shape[1]
    node_object, pos, present = node_object[:, :n], pos[:, :n], present[:, :n]
    reference = prepare(
        SceneGraphs(node_object, pos, present, present, scene_user, 2), trainer.model.semantic.inputs(trainer.objects)
    )
    assert batch.shape == reference.shape and batch.num_users == 2
    for name in ("semantic_input", "decoder_bias", "encoder_bias", "average", "node_user"):  # no masking in this config
        torch.testing.assert_close(getattr(batch, name), getattr(reference, name))
    torch.testing.assert_close(target, pos.flatten(0, 1))
    w, kw = trainer.model.loss_weights(present, torch.zeros(len(present), dtype=torch.long), torch.tensor([2]))
    torch.testing.assert_close(weights, w.flatten(0, 1))
    torch.testing.assert_close(kl_weight, kw[0])


def toy_trainer(dataset, scenes=("abstract_1",), kind="abstract", **config):
    scene_defs = [dataset.scene(s) for s in scenes]
    cfg = NeatNetConfig.preset(kind, **config)
    ids = [p.id for p in dataset.participants]
    norm = Normaliser.fit(training_positions(dataset, ids, scenes))
    words = WordVectorStore("unused", {o.name: torch.randn(cfg.word_dim).numpy() for s in scene_defs for o in s.objects})
    index = ObjectIndex.build(dataset_objects(scene_defs), words, cfg.word_dim, cfg.feature_dim)
    data = build_training_tensors(dataset, ids, list(scenes), norm, index, cfg.position_size, cfg.noise_for_scene)
    torch.manual_seed(0)
    return Trainer(data, index.table(), cfg, torch.device("cpu"))


def test_flat_sgd_step_equals_torch_sgd():
    dataset = make_toy_dataset(n_users=8, scenes=("abstract_1",))
    trainer = toy_trainer(dataset, node_masking=0.1, scene_masking=0.2)
    reference = copy.deepcopy(NeatNet(trainer.config))
    reference.load_state_dict(trainer.model.state_dict())
    optimizer = torch.optim.SGD(reference.parameters(), lr=trainer.config.lr, momentum=trainer.config.momentum)
    trainer.model.train()
    reference.train()
    torch.manual_seed(11)
    batches = trainer.epoch_batches() + trainer.epoch_batches()
    for batch, target, weights, kl_weight in batches:
        torch.manual_seed(len(target))  # same reparametrisation noise for both
        loss, *_ = trainer.model.loss_terms(batch, target, weights, kl_weight)
        trainer.flat.grad.zero_()
        loss.backward()
        trainer.sgd_step()
        torch.manual_seed(len(target))
        ref_loss, *_ = reference.loss_terms(batch, target, weights, kl_weight)
        optimizer.zero_grad()
        ref_loss.backward()
        optimizer.step()
        torch.testing.assert_close(loss, ref_loss)
    for (name, mine), (_, theirs) in zip(trainer.model.state_dict().items(), reference.state_dict().items()):
        torch.testing.assert_close(mine, theirs, msg=name)


def test_config_round_trip_and_presets():
    abstract = NeatNetConfig.preset("abstract")
    assert (abstract.lr, abstract.beta, abstract.graph_dim, abstract.normalise_features) == (0.10, 0.001, 20, True)
    assert NeatNetConfig.preset("abstract", scene_masking=True).beta == 0.01
    real = NeatNetConfig.preset("real", node_masking=True)
    assert (real.lr, real.batch_users, real.node_masking, real.beta) == (0.12, 6, 0.1, 0.01)
    assert (abstract.latent_fit_steps, abstract.fit_offset) == (20, True)  # whole scenes: u fitted to the example
    assert (real.latent_fit_steps, real.fit_offset) == (0, False)  # masking presets: the encoder's mean
    defaults = NeatNetConfig()
    assert (defaults.epochs, defaults.batch_users, defaults.momentum) == (2000, 4, 0.9)
    assert (defaults.lr_factor, defaults.lr_patience, defaults.lr_cooldown) == (0.5, 100, 80)
    assert NeatNetConfig.from_dict({**real.to_dict(), "unknown_field": 1}) == real
    with pytest.raises(ValueError, match="unknown scene kind"):
        NeatNetConfig.preset("kitchen")


def test_fitted_user_vector_explains_the_examples_better_than_the_encoder_mean():
    model = eval_model(latent_fit_steps=20)
    table, g = objects(), graphs([[0, 1, 2], [1, 2, 3], [0, 3]], [0, 0, 1])
    with torch.no_grad():
        mu, _ = model.user_vectors(table, g)
        s = model.node_semantics(table, g.node_object)
        before = model.example_error(s, g, mu.unsqueeze(0))[0]
    u = model.fit_user_vectors(table, g, mu, steps=20)
    with torch.no_grad():
        after = model.example_error(s, g, u.unsqueeze(0))[0]
    assert torch.all(after < before), (before, after)  # the search starts from mu, so never worse; strictly better here


def test_fitted_offset_moves_the_prediction_with_the_example():
    """fit_offset reads the person's offset off the example: the same example shifted by d gives
    the same layout shifted by d. u is the best of the fit's grid (the encoder's mean, which sees
    absolute positions and so differs between the two, is left out)."""
    model = eval_model(latent_fit_steps=20, fit_offset=True)
    table, g = objects(), graphs([[0, 1, 2, 3]], [0])
    shifted = SceneGraphs(g.node_object, g.pos + torch.tensor([0.3, -0.2, 0.0, 0.0]), g.present, g.visible, g.scene_user, 1)

    def layout(graph: SceneGraphs) -> torch.Tensor:
        grid = torch.cartesian_prod(*[torch.linspace(-3.0, 3.0, 21)] * 2).unsqueeze(1)  # the fit's own search
        with torch.no_grad():
            s = model.node_semantics(table, graph.node_object)
            u = grid[model.example_error(s, graph, grid)[:, 0].argmin()]
            pred = model.decode_examples(s, graph, u.unsqueeze(0))[0]
            return (pred + model.example_offsets(pred, graph))[0, :, :2]

    assert torch.allclose(layout(shifted), layout(g) + torch.tensor([0.3, -0.2]), atol=1e-5)
