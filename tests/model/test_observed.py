"""NeatNet conditions on what it observes: training batches with observed objects, the paper's
protocol as the case with nothing observed, and the mirror probe on a sorting study."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, TrainedNeatNet
from model.data import Pose, Target
from model.neatnet import LEGACY, NeatNetConfig, Observation
from model.methods.base import TrainingData, UserExamples, get_method
from sim_scenes.sorting import generate, observation_split
from tests.model.conftest import make_toy_dataset
from tests.model.test_neatnet import toy_trainer


def test_observed_batches_hide_the_objects_to_place_from_the_encoder_and_score_only_them():
    trainer = toy_trainer(make_toy_dataset(n_users=8), scenes=("dining",), kind="real", observed_input=True, observed_share=1.0)
    torch.manual_seed(0)
    for batch, _, weights, _ in trainer.epoch_batches():
        observed = batch.observed.flatten()
        present = torch.isfinite(batch.decoder_bias).sum(dim=2).flatten() > 1  # (every toy scene has several objects)
        assert batch.observed.any(dim=1).all() and (present & ~observed).view(batch.shape).any(dim=1).all()
        assert (weights[observed] == 0).all() and (weights[present & ~observed][:, :2] > 0).all()
        assert (batch.encoder_input[~observed] == 0).all()  # the encoder sees only what is observed
        torch.testing.assert_close(batch.observed_pos[observed], batch.encoder_input[observed])


def test_a_config_saved_before_the_context_fields_keeps_how_it_was_trained():
    old = NeatNetConfig.from_dict({"observed_input": True})  # a checkpoint's config without the newer fields
    assert old.context_floor == LEGACY["context_floor"]
    new = NeatNetConfig(observed_input=True)
    assert NeatNetConfig.from_dict(new.to_dict()) == new and new.context_floor != old.context_floor


def test_nothing_observed_is_the_decoder_alone():
    """The paper's protocol is the special case: an empty observation decodes as no observation."""
    trainer = toy_trainer(make_toy_dataset(n_users=2), scenes=("dining",), kind="real", observed_input=True)
    model = trainer.model.eval()
    graphs_s = model.node_semantics(trainer.objects, trainer.data.node_object)
    present = trainer.data.present
    u = torch.randn(present.shape[0], model.config.latent_dim)
    with torch.no_grad():
        alone = model.decode(graphs_s, present, u)
        inputs = model.semantic.inputs(trainer.objects)[trainer.data.node_object.flatten()]
        empty = model.decode(
            graphs_s, present, u, Observation(torch.zeros_like(present), torch.zeros(present.numel(), 4), inputs)
        )
    torch.testing.assert_close(alone, empty)


def mirror_probe(decoder_sees: bool) -> float:
    """The share of test scenes of a small sorting study whose answers move by more than 1 cm when
    the observed objects are mirrored (x -> -x), for NeatNet with or without observed input (the
    paper's decoder sees them only through u, which moves them too once it carries something)."""
    study = generate(participants=40, test=10, seed=3)
    scenes = {s.id: s for s in study.dataset.scenes}
    users = [
        UserExamples(p.id, {a.scene: {pl.object: Pose(pl.x, pl.y) for pl in a.placements}})
        for p in study.dataset.participants
        if p.id in study.train_ids
        for a in p.arrangements
    ]
    method = get_method("NeatNet", overrides={"epochs": 30, "observed_input": decoder_sees})
    method.fit(TrainingData({s: scenes[s] for u in users for s in u.arrangements}, users, study.dataset))
    rng = np.random.default_rng(0)
    moved = []
    for p in study.dataset.participants:
        if p.id not in study.test_ids:
            continue
        a = p.arrangements[0]
        observed, asked = observation_split(rng, study.truth[p.id], study.held_out)
        seen = {pl.object: Pose(pl.x, pl.y) for pl in a.placements if pl.object in observed}
        target = Target(scenes[a.scene], asked)
        answer, mirrored = method.predict_many(
            [
                (UserExamples(p.id, {a.scene: seen}, {a.scene: scenes[a.scene]}), target),
                (
                    UserExamples(p.id, {a.scene: {o: Pose(-q.x, q.y) for o, q in seen.items()}}, {a.scene: scenes[a.scene]}),
                    target,
                ),
            ]
        )
        moved.append(max(answer[o].distance(mirrored[o]) for o in asked) > 0.01)
    return float(np.mean(moved))


def test_mirrored_observations_move_the_answers():
    assert mirror_probe(decoder_sees=True) >= 0.9


def test_a_checkpoint_of_the_earlier_context_design_is_refused_by_name(tmp_path):
    """Its weights (ctx_query, ...) do not fit this context: loading says so and what to do,
    rather than failing in load_state_dict."""
    path = tmp_path / "old.pt"
    torch.save(
        {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "model": {"ctx_query.weight": torch.zeros(2, 2)}}, path
    )
    with pytest.raises(ValueError, match="earlier design of the observed-object context.*train it again"):
        TrainedNeatNet.read_checkpoint(path)
