"""NeatNet's optimisation loop: augmentation, SGD over one flat parameter, one epoch at a time.

    trainer = Trainer(data, index.table(), config, device)
    row = trainer.run_epoch()  # {"epoch", "loss", "recon", "kl", "lr"}

`model.train.train` builds the tensors, runs the epochs and writes checkpoints around it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from model.data import TrainingTensors
from model.neatnet import NeatNet, NeatNetConfig, ObjectTable, PreparedGraphs, attention_bias


def augment(
    pos: torch.Tensor, present: torch.Tensor, noise_std: torch.Tensor, config: NeatNetConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Training-time encoder input for users [U, K, N, P] / [U, K, N] at once: Gaussian noise on
    (x, y) (std per scene slot, noise_std [K]) and the visible mask after node masking and scene
    masking (a hidden scene is still decoded; each user keeps at least one visible scene)."""
    noise = torch.randn_like(pos[..., :2]) * noise_std.view(1, -1, 1, 1)  # [U, K, N, 2]
    noisy = torch.cat([pos[..., :2] + noise, pos[..., 2:]], dim=3)
    visible = present
    if config.node_masking > 0:
        visible = visible & (torch.rand(present.shape, device=present.device) >= config.node_masking)
    if config.scene_masking > 0:
        exists = present.any(dim=2)  # [U, K]
        score = torch.rand(exists.shape, device=present.device).masked_fill(~exists, -1.0)
        hidden = (score < config.scene_masking) & exists
        keep = torch.nn.functional.one_hot(score.argmax(dim=1), exists.shape[1]).bool()  # best-scored scene survives
        visible = visible & ~(hidden & ~keep).unsqueeze(2)
    return noisy, visible


def flat_parameters(model: torch.nn.Module) -> torch.nn.Parameter:
    """Re-home every parameter of `model` (and its .grad) as a view into one flat tensor (and one
    flat gradient), returned as a single Parameter for the optimiser. SGD then updates all
    weights in a few tensor operations instead of a few per parameter tensor, and zeroing the
    gradients is one fill. Autograd accumulates into the existing .grad views in place, so the
    arithmetic is exactly that of SGD over the separate tensors. Call after moving the model to
    its device; zero gradients with `flat.grad.zero_()` (never set them to None)."""
    params = list(model.parameters())
    flat = torch.nn.Parameter(torch.cat([p.detach().reshape(-1) for p in params]))
    flat.grad = torch.zeros_like(flat)
    offset = 0
    for p in params:
        n = p.numel()
        p.data = flat.data[offset : offset + n].view_as(p)
        p.grad = flat.grad[offset : offset + n].view_as(p)
        offset += n
    return flat


class Trainer:
    """The optimisation loop of one run; state round-trips through checkpoints.

    Per epoch the users are permuted and augmented all at once; a batch is then a slice of
    consecutive users, flattened to [B * K] scene graphs (the supergraph) - no Python loop over
    users, scenes or nodes, one forward and one backward pass per batch."""

    def __init__(self, data: TrainingTensors, objects: ObjectTable, config: NeatNetConfig, device: torch.device):
        self.data, self.objects, self.config, self.device = data.to(device), objects.to(device), config, device
        self.model = NeatNet(config).to(device)
        self.flat = flat_parameters(self.model)
        self.optimizer = torch.optim.SGD([self.flat], lr=config.lr, momentum=config.momentum)
        self.scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
            self.optimizer, mode="min", factor=config.lr_factor, patience=config.lr_patience, cooldown=config.lr_cooldown
        )
        self.epoch = 0
        self.steps = 0
        self.history: list[dict[str, float]] = []
        self._noise = self.data.noise_std
        self.num_objects = self.objects.is_real.shape[0]

    def state(self) -> dict:
        state = {
            "epoch": self.epoch, "steps": self.steps, "history": self.history,
            "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
            "rng_state": torch.get_rng_state(),
        }
        if self.device.type == "cuda":
            state["cuda_rng_state"] = torch.cuda.get_rng_state(self.device)
        return state

    def load_state(self, state: dict) -> None:
        self.epoch, self.steps, self.history = state["epoch"], state["steps"], list(state["history"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng_state"])
        if "cuda_rng_state" in state and self.device.type == "cuda":
            torch.cuda.set_rng_state(state["cuda_rng_state"], self.device)

    def epoch_batches(self) -> list[tuple[PreparedGraphs, torch.Tensor, torch.Tensor, torch.Tensor]]:
        """This epoch's batches: (prepared graphs, clean target [M, P], error weights [M, P], KL
        weight) - see NeatNet.loss_weights.
        Users are shuffled and every per-node quantity is built for all users at once; a batch
        is then a slice of consecutive users (equal to `prepare` on that batch's SceneGraphs)."""
        data, c, model = self.data, self.config, self.model
        with torch.no_grad():
            order = torch.randperm(data.num_users).to(self.device)
            node_object, pos, present = data.node_object[order], data.pos[order], data.present[order]  # [U, K, N, ...]
            noisy, visible = augment(pos, present, self._noise, c)
            u, k, n = present.shape
            onehot = F.one_hot(node_object.reshape(u, k * n), self.num_objects).to(torch.float32)  # [U, K*N, O]
            encoder_input = (noisy * visible.unsqueeze(3)).view(u, k * n, pos.shape[3])
            encoder_bias = attention_bias(visible.view(u * k, n)).view(u, k, n, n)
            decoder_bias = attention_bias(present.view(u * k, n)).view(u, k, n, n)
            seen = visible.any(dim=2).to(torch.float32)  # [U, K]
            share = seen / seen.sum(dim=1, keepdim=True).clamp(min=1.0)
            node_weight = (share.unsqueeze(2) * visible).view(u, k * n)  # each user's weight of each of their nodes
            batches = []
            for start in range(0, u, c.batch_users):
                users = slice(start, start + c.batch_users)
                b = min(c.batch_users, u - start)
                eye = torch.eye(b, device=self.device).unsqueeze(2)  # [B, B, 1]
                batch = PreparedGraphs(
                    (b * k, n), onehot[users].flatten(0, 1), encoder_input[users].flatten(0, 1),
                    encoder_bias[users].flatten(0, 1), decoder_bias[users].flatten(0, 1),
                    (eye * node_weight[users].unsqueeze(0)).view(b, b * k * n),  # block diagonal: user i's nodes only
                    eye.squeeze(2).repeat_interleave(k * n, dim=0), b,  # [B*K*N, B] one-hot node -> user
                )
                weights, kl_weight = model.loss_weights(present[users].flatten(0, 1), b)
                batches.append((batch, pos[users].flatten(0, 2), weights.flatten(0, 1), kl_weight))
        return batches

    def sgd_step(self) -> None:
        """torch.optim.SGD's update (momentum, no dampening / Nesterov / weight decay) on the one
        flat parameter, without the optimiser's per-call Python machinery; the momentum buffer
        lives in self.optimizer.state so state_dict() and the LR scheduler work unchanged."""
        group = self.optimizer.param_groups[0]
        state = self.optimizer.state[self.flat]
        grad = self.flat.grad
        buf = state.get("momentum_buffer")
        with torch.no_grad():
            if buf is None:
                buf = state["momentum_buffer"] = grad.clone()
            else:
                buf.mul_(group["momentum"]).add_(grad)
            self.flat.add_(buf, alpha=-group["lr"])

    def run_epoch(self) -> dict[str, float]:
        model = self.model
        model.train()
        totals = []
        for batch, target, weights, kl_weight in self.epoch_batches():
            loss, recon, kl, _ = model.loss_terms(self.objects, batch, target, weights, kl_weight)
            self.flat.grad.zero_()
            loss.backward()
            self.sgd_step()
            totals.append(torch.stack([loss, recon, kl]).detach())
        self.steps += len(totals)
        self.epoch += 1
        loss, recon, kl = torch.stack(totals).mean(dim=0).tolist()  # the only host sync of the epoch
        self.scheduler.step(loss)
        row = {"epoch": self.epoch, "loss": loss, "recon": recon, "kl": kl, "lr": self.optimizer.param_groups[0]["lr"]}
        self.history.append(row)
        return row
