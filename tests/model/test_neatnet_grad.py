"""The hand-written loss gradient of model/neatnet_grad.py equals autograd's gradient of
NeatNet.loss_terms (float64, masked and padded batches of real and abstract scenes) and finite
differences (gradcheck), and training with it takes autograd's steps."""

from __future__ import annotations

import copy
import dataclasses

import torch

from model.neatnet import NeatNet, PreparedGraphs
from model.neatnet_grad import LossGradient
from model.trainer import flat_parameters
from tests.model.conftest import make_toy_dataset
from tests.model.test_neatnet import toy_trainer


def masked_trainer(**config):
    """8 users of a real and an abstract scene (different sizes, so batches are padded), with node
    and scene masking (hidden nodes and scenes in the encoder)."""
    return toy_trainer(
        make_toy_dataset(n_users=8), scenes=("dining", "abstract_1"), kind="real", node_masking=0.3, scene_masking=0.3, **config
    )


def as_float64(batch: PreparedGraphs, *tensors: torch.Tensor) -> tuple:
    values = {f.name: getattr(batch, f.name) for f in dataclasses.fields(batch)}
    batch = PreparedGraphs(**{k: v.double() if torch.is_tensor(v) and v.is_floating_point() else v for k, v in values.items()})
    return (batch, *(t.double() for t in tensors))


def float64_model(trainer) -> tuple[NeatNet, torch.nn.Parameter]:
    model = copy.deepcopy(trainer.model).double().train()
    return model, flat_parameters(model)


def autograd_gradient(model: NeatNet, flat: torch.nn.Parameter, seed: int, batch, target, weights, kl_weight):
    flat.grad.zero_()
    torch.manual_seed(seed)
    loss, recon, kl, _ = model.loss_terms(batch, target, weights, kl_weight)
    loss.backward()
    return torch.stack([loss, recon, kl]).detach(), flat.grad.clone()


def test_gradient_equals_autograd_on_masked_padded_batches():
    trainer = masked_trainer()
    model, flat = float64_model(trainer)
    gradient = LossGradient(model, flat)
    torch.manual_seed(2)
    batches = trainer.epoch_batches()
    assert any(bool((b.encoder_bias != b.decoder_bias).any()) for b, *_ in batches)  # masking hides some nodes
    assert any(bool(torch.isinf(b.decoder_bias).any()) for b, *_ in batches)  # and some scenes are padded
    for k, raw in enumerate(batches):
        batch, target, weights, kl_weight = as_float64(*raw)
        torch.manual_seed(k)
        terms = gradient(batch, target, weights, kl_weight)
        mine = flat.grad.clone()
        expected_terms, expected = autograd_gradient(model, flat, k, batch, target, weights, kl_weight)
        torch.testing.assert_close(terms, expected_terms, rtol=1e-12, atol=1e-14)
        assert float(expected.norm()) > 0
        torch.testing.assert_close(mine, expected, rtol=1e-10, atol=1e-12)


def test_every_parameter_gets_its_own_gradient():
    """Each parameter's slice of the flat gradient is autograd's for that parameter (a gradient
    written to the wrong view would still have the right norm)."""
    trainer = masked_trainer()
    model, flat = float64_model(trainer)
    torch.manual_seed(4)
    batch, target, weights, kl_weight = as_float64(*trainer.epoch_batches()[0])
    torch.manual_seed(0)
    LossGradient(model, flat)(batch, target, weights, kl_weight)
    mine = {name: p.grad.clone() for name, p in model.named_parameters()}
    autograd_gradient(model, flat, 0, batch, target, weights, kl_weight)
    for name, p in model.named_parameters():
        assert float(p.grad.abs().max()) > 0, name
        torch.testing.assert_close(mine[name], p.grad, rtol=1e-10, atol=1e-12, msg=name)


def test_the_observed_context_trains_through_autograd():
    """The context's likelihood term has no hand-written gradient: such a model trains through
    autograd, and every context parameter gets a gradient there."""
    trainer = masked_trainer(observed_input=True, observed_share=0.7)
    assert trainer.gradient is None
    torch.manual_seed(2)
    batch, target, weights, kl_weight = next((b, *rest) for b, *rest in trainer.epoch_batches() if b.observed.any())
    trainer.flat.grad.zero_()
    trainer.model.loss_terms(batch, target, weights, kl_weight)[0].backward()
    for name, p in trainer.model.named_parameters():
        if name.startswith("ctx_"):
            assert float(p.grad.abs().max()) > 0, name


class _ManualLoss(torch.autograd.Function):
    """The loss as a function of the flat parameter values, with LossGradient as its backward pass
    (the same reparametrisation noise on every call), for torch.autograd.gradcheck."""

    @staticmethod
    def forward(ctx, values, gradient, flat, batch, target, weights, kl_weight):
        flat.data.copy_(values)
        torch.manual_seed(0)
        loss = gradient(batch, target, weights, kl_weight)[0]
        ctx.save_for_backward(flat.grad.clone())
        return loss

    @staticmethod
    def backward(ctx, grad_loss):
        (grad,) = ctx.saved_tensors
        return grad_loss * grad, None, None, None, None, None, None


def test_gradient_matches_finite_differences():
    trainer = masked_trainer()
    model, flat = float64_model(trainer)
    gradient = LossGradient(model, flat)
    torch.manual_seed(1)
    batch, target, weights, kl_weight = as_float64(*trainer.epoch_batches()[1])
    values = flat.detach().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda v: _ManualLoss.apply(v, gradient, flat, batch, target, weights, kl_weight),
        (values,),
        fast_mode=True,
    )


def test_training_with_the_gradient_takes_autograds_steps():
    """Two epochs with the hand-written gradient and two through autograd (the fallback) from the
    same weights and seed end at the same weights and history (float32)."""
    torch.manual_seed(0)
    fast = masked_trainer()
    torch.manual_seed(0)  # the same random word vectors
    slow = masked_trainer()
    assert fast.gradient is not None
    slow.gradient = None
    for trainer in (fast, slow):
        torch.manual_seed(9)
        trainer.run_epoch(), trainer.run_epoch()
    torch.testing.assert_close(fast.flat.detach(), slow.flat.detach(), rtol=1e-4, atol=1e-5)
    for mine, theirs in zip(fast.history, slow.history):
        assert mine.keys() == theirs.keys()
        for key in mine:
            assert abs(mine[key] - theirs[key]) <= 1e-5 * max(1.0, abs(theirs[key])), key
