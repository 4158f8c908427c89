"""NeatNet's training loss and its gradient, written out by hand (no autograd).

A training step on graphs of ~10 nodes costs what its tensor operations' fixed overhead costs
(a few microseconds each), not arithmetic: through autograd, `NeatNet.loss_terms` records ~70
forward operations and its backward pass replays ~100 nodes. `LossGradient` computes the same
loss and the same d loss / d parameters - the same network and maths, only evaluated in fewer
operations - and writes the gradient straight into the one flat gradient of
`model.trainer.flat_parameters`:

- no autograd graph: the forward pass keeps the few intermediates the backward pass needs;
- the GAT's two products of the node features (lin, the residual root) are one product, and so
  are the two attention vectors (att_src, att_dst): each pair sits side by side in the flat
  parameter, so one [2H, F] / [2, H] view serves both, in both directions;
- the activations' backward passes are ATen's fused kernels (leaky_relu_backward, elu_backward,
  _softmax_backward_data), and each weight's gradient is one product written in place;
- the attention matrix is held transposed, so that its softmax runs over a middle dimension,
  CPU's faster kernel for rows of ~10 nodes.

Covers the paper's configuration (one attention head, residual GAT); `LossGradient.supports` says
when, and training falls back to autograd otherwise (also with the observed-object context, whose
likelihood term autograd differentiates). Tested against autograd, and against finite
differences, in float64 (tests/model/test_neatnet_grad.py).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.neatnet import NeatNet, NeatNetConfig, PreparedGraphs

_leaky_backward = torch.ops.aten.leaky_relu_backward.default
_elu_backward = torch.ops.aten.elu_backward.default
SLOPE = 0.2  # every LeakyReLU of the network (PyG's GAT default and the FC layers')


class _Linear:
    """One nn.Linear as views into the flat parameter and its gradient: forward y = x W^T + b,
    and the backward step that writes dW, db in place."""

    def __init__(self, layer: nn.Linear):
        self.weight, self.weight_t, self.bias = layer.weight.detach(), layer.weight.detach().t(), layer.bias.detach()
        self.grad_weight, self.grad_bias = layer.weight.grad, layer.bias.grad

    def forward(self, x: Tensor) -> Tensor:
        return torch.addmm(self.bias, x, self.weight_t)

    def backward(self, grad: Tensor, x: Tensor) -> Tensor:
        """grad = d loss / d y, x the layer's input -> d loss / d x (dW, db written)."""
        torch.mm(grad.t(), x, out=self.grad_weight)
        torch.sum(grad, 0, out=self.grad_bias)
        return torch.mm(grad, self.weight)


def _span(flat: Tensor, parts: list[Tensor]) -> Tensor:
    """The 1-d view of `flat` that holds `parts` (views of it that follow each other, in order)."""
    size = flat.element_size()
    start = (parts[0].data_ptr() - flat.data_ptr()) // size
    end = start
    for part in parts:
        if (part.data_ptr() - flat.data_ptr()) // size != end:
            raise ValueError("the parameters do not follow each other in the flat parameter")
        end += part.numel()
    return flat[start:end]


def _semantic_input_order(hidden: int, word_dim: int, feature_dim: int, device: torch.device) -> Tensor:
    """Positions in the flattened [hidden, word_dim + feature_dim + 2] gradient of the semantic
    extractor's one input layer of word_in.weight, word_in.bias, feature_in.weight, feature_in.bias,
    in that (the flat parameter's) order."""
    index = torch.arange(hidden * (word_dim + feature_dim + 2), device=device).view(hidden, -1)
    words, features = index[:, :word_dim], index[:, word_dim : word_dim + feature_dim]
    return torch.cat([words.flatten(), index[:, -2], features.flatten(), index[:, -1]])


def _side_by_side(flat: nn.Parameter, first: Tensor, second: Tensor, rows: int) -> tuple[Tensor, Tensor]:
    """Two parameters that follow each other in the flat parameter as one [rows, -1] matrix
    (`first` its top rows, `second` the bottom ones), in the flat parameter and in its gradient."""
    return (
        _span(flat.data, [first.detach(), second.detach()]).view(rows, -1),
        _span(flat.grad, [first.grad, second.grad]).view(rows, -1),
    )


class _GAT:
    """NeatNet's residual one-head dense GAT (model.neatnet.dense_gat with a root weight):
    h = bias + W_r x + softmax_j(leaky(a_dst . W x_i + a_src . W x_j) + mask) W x_j."""

    def __init__(self, gat: nn.Module, root: nn.Linear, flat: nn.Parameter, input_grad_columns: int):
        self.width = gat.out_channels
        self.slope = gat.negative_slope
        self.lin_t, self.root_t = gat.lin.weight.detach().t(), root.weight.detach().t()
        # backward: [W; W_r] [2H, F] and [att_src; att_dst] [2, H], each one view of the flat parameter
        self.weights, self.grad_weights = _side_by_side(flat, gat.lin.weight, root.weight, 2 * self.width)
        self.input_weights = self.weights[:, :input_grad_columns]  # the input columns whose gradient is wanted
        self.att, self.grad_att = _side_by_side(flat, gat.att_src, gat.att_dst, 2)
        self.att_t = self.att.t()
        self.bias, self.grad_bias = gat.bias.detach(), gat.bias.grad

    def forward(self, x: Tensor, mask: Tensor) -> tuple[Tensor, tuple[Tensor, Tensor, Tensor]]:
        """x [M, F] of S scenes of N nodes, mask [S, N, N] the additive attention bias ->
        h [M, H] and what the backward pass needs. The attention is held transposed, [S, j, i]
        (source j, destination i) and normalised over dim 1: CPU softmax over a middle dimension
        of 8-15 entries is ~3x faster than over the last one (and its backward ~5x)."""
        s, n, _ = mask.shape
        w = torch.mm(x, self.lin_t).view(s, n, self.width)  # W x
        a = torch.mm(w.view(s * n, self.width), self.att_t).view(s, n, 2)  # [..., 0] a_src . W x, [..., 1] a_dst . W x
        raw = a[:, :, :1] + a[:, None, :, 1]  # [S, j, i]
        alpha = torch.softmax(F.leaky_relu(raw, self.slope) + mask.transpose(1, 2), dim=1)  # [S, j, i]
        base = torch.addmm(self.bias, x, self.root_t).view(s, n, self.width)  # bias + W_r x
        h = torch.baddbmm(base, alpha.transpose(1, 2), w).view(s * n, self.width)
        return h, (w, raw, alpha)

    def backward(self, grad: Tensor, x: Tensor, saved: tuple[Tensor, Tensor, Tensor]) -> Tensor:
        """grad = d loss / d h [M, H] -> d loss / d x [M, input_grad_columns] (the layer's
        gradients written)."""
        w, raw, alpha = saved
        s, n, _ = alpha.shape
        torch.sum(grad, 0, out=self.grad_bias)
        grad3 = grad.view(s, n, self.width)
        grad_w = torch.bmm(alpha, grad3).view(s * n, self.width)  # through alpha @ W x
        grad_alpha = torch.bmm(w, grad3.transpose(1, 2))  # [S, j, i]
        grad_raw = _leaky_backward(torch._softmax_backward_data(grad_alpha, alpha, 1, alpha.dtype), raw, self.slope, False)
        grad_a = torch.stack([grad_raw.sum(2), grad_raw.sum(1)], dim=2).view(s * n, 2)  # d a_src, d a_dst per node
        torch.mm(grad_a.t(), w.view(s * n, self.width), out=self.grad_att)
        grad_both = torch.cat([torch.addmm(grad_w, grad_a, self.att), grad], dim=1)  # d (W x | W_r x)
        torch.mm(grad_both.t(), x, out=self.grad_weights)
        return torch.mm(grad_both, self.input_weights)


class LossGradient:
    """`NeatNet.loss_terms` of a training batch (the model in training mode: u sampled with
    torch.randn_like, as `NeatNet.reparametrize` does) and its gradient, which is written into
    `flat.grad` (replacing it: no zeroing needed). `flat` is `flat_parameters(model)`."""

    @staticmethod
    def supports(config: NeatNetConfig) -> bool:
        return config.gat_heads == 1 and config.gat_residual and not config.observed_input

    def __init__(self, model: NeatNet, flat: nn.Parameter):
        if not self.supports(model.config):
            raise ValueError("LossGradient covers one attention head with the residual GAT, without the observed-object context")
        semantic = model.semantic
        self.word_dim, self.feature_dim = semantic.word_in.in_features, semantic.feature_in.in_features
        # SemanticExtractor.from_inputs' one input layer [word_in | feature_in | their biases]
        self.semantic_in = [
            semantic.word_in.weight.detach(),
            semantic.feature_in.weight.detach(),
            semantic.word_in.bias.detach().unsqueeze(1),
            semantic.feature_in.bias.detach().unsqueeze(1),
        ]
        # its gradient [Hs, Din] goes to word_in.weight, .bias, feature_in.weight, .bias, which
        # follow each other in the flat gradient: one gather in the flat order instead of four copies
        self.semantic_in_grad = _span(
            flat.grad,
            [
                semantic.word_in.weight.grad,
                semantic.word_in.bias.grad,
                semantic.feature_in.weight.grad,
                semantic.feature_in.bias.grad,
            ],
        )
        self.semantic_in_order = _semantic_input_order(
            semantic.word_in.out_features, self.word_dim, self.feature_dim, flat.device
        )
        self.semantic_out = _Linear(semantic.out)
        c = model.config
        self.enc_gat = _GAT(model.enc_gat, model.enc_root, flat, c.semantic_dim)  # no gradient for the positions
        self.enc_node = _Linear(model.enc_node)
        self.extractor = (_Linear(model.extractor[0]), _Linear(model.extractor[2]))
        self.dec_gat = _GAT(model.dec_gat, model.dec_root, flat, c.semantic_dim + c.latent_dim)
        self.dec_node = (_Linear(model.dec_node[0]), _Linear(model.dec_node[2]))
        self.semantic_dim, self.latent_dim = model.config.semantic_dim, model.config.latent_dim

    def __call__(self, batch: PreparedGraphs, target: Tensor, weights: Tensor, kl_weight: Tensor) -> Tensor:
        """-> [3] (loss, recon, mean KL per user), as loss_terms' first three values (detached)."""
        with torch.no_grad():
            return self._step(batch, target, weights, kl_weight)

    def _step(self, batch: PreparedGraphs, target: Tensor, weights: Tensor, kl_weight: Tensor) -> Tensor:
        # --- forward: loss_terms, keeping what the backward pass needs ---
        inputs = batch.semantic_input
        semantic_pre = torch.mm(inputs, torch.cat(self.semantic_in, dim=1).t())  # [M, Hs]
        semantic_hidden = F.leaky_relu(semantic_pre, SLOPE)
        s = self.semantic_out.forward(semantic_hidden)  # [M, Ds]
        enc_x = torch.cat([s, batch.encoder_input], dim=1)
        enc_h, enc_saved = self.enc_gat.forward(enc_x, batch.encoder_bias)
        enc_act = F.elu(enc_h)
        nodes = self.enc_node.forward(enc_act)  # [M, G]
        graph = torch.mm(batch.average, nodes)  # [U, G]
        ext_first, ext_last = self.extractor
        ext_pre = ext_first.forward(graph)
        ext_hidden = F.leaky_relu(ext_pre, SLOPE)
        mu, logvar = ext_last.forward(ext_hidden).chunk(2, dim=1)  # [U, L] each
        variance = logvar.exp()
        noise = torch.randn_like(mu) * variance.sqrt()  # u = mu + noise (NeatNet.reparametrize: sigma = exp(logvar / 2))
        u_node = torch.mm(batch.node_user, mu + noise)
        dec_x = torch.cat([s, u_node], dim=1)
        dec_h, dec_saved = self.dec_gat.forward(dec_x, batch.decoder_bias)
        dec_act = F.elu(dec_h)
        dec_first, dec_last = self.dec_node
        dec_pre = dec_first.forward(dec_act)
        dec_hidden = F.leaky_relu(dec_pre, SLOPE)
        own = dec_last.forward(dec_hidden)  # [M, P]
        error = own - target  # [M, P]
        weighted = error * weights
        recon = (weighted * error).sum()
        kl = 0.5 * (torch.addcmul(variance - logvar, mu, mu).sum() - mu.numel())  # summed over users
        loss = recon + kl_weight * kl

        # --- backward ---
        grad_pred = weighted + weighted  # d recon / d pred = 2 * weights * error
        grad = dec_last.backward(grad_pred, dec_hidden)
        grad = dec_first.backward(_leaky_backward(grad, dec_pre, SLOPE, False), dec_act)
        grad = self.dec_gat.backward(_elu_backward(grad, 1.0, 1.0, 1.0, False, dec_h), dec_x, dec_saved)
        grad_s, grad_u = grad.split_with_sizes([self.semantic_dim, self.latent_dim], dim=1)
        grad_u = torch.mm(batch.node_user.t(), grad_u)  # [U, L]
        # u = mu + eps * exp(logvar / 2); kl = sum(mu^2 + exp(logvar) - logvar - 1) / 2
        grad_mu = torch.addcmul(grad_u, mu, kl_weight)
        grad_logvar = 0.5 * torch.addcmul(grad_u * noise, variance - 1, kl_weight)
        grad = ext_last.backward(torch.cat([grad_mu, grad_logvar], dim=1), ext_hidden)
        grad = ext_first.backward(_leaky_backward(grad, ext_pre, SLOPE, False), graph)
        grad = self.enc_node.backward(torch.mm(batch.average.t(), grad), enc_act)
        grad = self.enc_gat.backward(_elu_backward(grad, 1.0, 1.0, 1.0, False, enc_h), enc_x, enc_saved)
        grad = self.semantic_out.backward(grad_s + grad, semantic_hidden)
        grad_in = torch.mm(_leaky_backward(grad, semantic_pre, SLOPE, False).t(), inputs)  # [Hs, Din]
        torch.take(grad_in, self.semantic_in_order, out=self.semantic_in_grad)  # (torch_geometric wraps index_select in Python)
        return torch.stack([loss, recon, kl / max(mu.shape[0], 1)])
