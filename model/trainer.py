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
from model.neatnet_grad import LossGradient


def augment(
    pos: torch.Tensor,
    present: torch.Tensor,
    noise_std: torch.Tensor,
    owner: torch.Tensor,
    num_users: int,
    config: NeatNetConfig,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Training-time encoder input for scene instances [I, N, P] / [I, N] of `num_users` users at
    once (owner [I]: each instance's user): Gaussian noise on (x, y) (std per instance,
    noise_std [I]) and the visible mask after node masking and scene masking (a hidden scene is
    still decoded; each user keeps at least one visible scene)."""
    noise = torch.randn_like(pos[..., :2]) * noise_std.view(-1, 1, 1)  # [I, N, 2]
    noisy = torch.cat([pos[..., :2] + noise, pos[..., 2:]], dim=2)
    visible = present
    if config.node_masking > 0:
        visible = visible & (torch.rand(present.shape, device=present.device) >= config.node_masking)
    if config.scene_masking > 0:
        score = torch.rand(owner.shape, device=present.device)  # [I]
        best = torch.full((num_users,), -1.0, device=present.device).scatter_reduce(0, owner, score, "amax")
        hidden = (score < config.scene_masking) & (score < best[owner])  # each user's best-scored scene survives
        visible = visible & ~hidden.unsqueeze(1)
    return noisy, visible


def observe(present: torch.Tensor, share: float) -> torch.Tensor:
    """present [I, N] -> observed [I, N]: in a random `share` of the instances with two or more
    objects, a random 1 to n-1 of their objects (uniform count, then a uniform subset); none
    elsewhere. The objects to place are the rest."""
    n = present.sum(dim=1)  # [I]
    chosen = (torch.rand(n.shape, device=present.device) < share) & (n >= 2)
    count = (torch.rand(n.shape, device=present.device) * (n - 1).clamp(min=0)).long() + 1  # 1..n-1
    score = torch.rand(present.shape, device=present.device).masked_fill_(~present, 2.0)
    rank = score.argsort(dim=1).argsort(dim=1)  # a random order of each instance's objects
    return present & chosen.unsqueeze(1) & (rank < count.unsqueeze(1))


def batch_nodes(t: torch.Tensor, cut: tuple[slice, slice]) -> torch.Tensor:
    """A per-instance tensor [I, N, ...] -> one batch's node rows [S * n, ...] (`cut`: its scenes, its n nodes)."""
    return t[cut].flatten(0, 1)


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

    Per epoch the users are permuted and the scenes they arranged augmented all at once; a batch
    is then a slice of consecutive users' scenes (the supergraph) - no Python loop over users,
    scenes or nodes, one forward and one backward pass per batch."""

    def __init__(self, data: TrainingTensors, objects: ObjectTable, config: NeatNetConfig, device: torch.device):
        self.data, self.objects, self.config, self.device = data.to(device), objects.to(device), config, device
        self.model = NeatNet(config).to(device)
        with torch.no_grad():  # the extractor's weight-independent input, once per dataset
            self.semantic_input = self.model.semantic.inputs(self.objects)  # [O, Din]
        self.flat = flat_parameters(self.model)
        # the loss's gradient written out (model/neatnet_grad.py): the same step in far fewer
        # tensor operations than autograd's; None: through autograd (loss_terms + backward)
        self.gradient = LossGradient(self.model, self.flat) if LossGradient.supports(config) else None
        self.optimizer = torch.optim.SGD([self.flat], lr=config.lr, momentum=config.momentum)
        self.scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
            self.optimizer, mode="min", factor=config.lr_factor, patience=config.lr_patience, cooldown=config.lr_cooldown
        )
        self.epoch = 0
        self.steps = 0
        self.history: list[dict[str, float]] = []

    def state(self) -> dict:
        state = {
            "epoch": self.epoch,
            "steps": self.steps,
            "history": self.history,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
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
        Users are shuffled and every per-node quantity - augmentation, attention masks, averaging
        weights, loss weights - is built for all the scenes they arranged at once; a batch is then
        a slice of consecutive instances (the scenes of consecutive users), cut to its own largest
        scene - equal to `prepare` on that batch's SceneGraphs. The loop over batches only slices."""
        data, c, model = self.data, self.config, self.model
        with torch.no_grad():
            order = torch.randperm(data.num_users).to(self.device)
            rows, counts = data.instances(order)  # [I] the users' scenes in the new order, [U]
            u, b = data.num_users, c.batch_users
            owner = torch.repeat_interleave(torch.arange(u, device=self.device), counts)  # [I] user, in batch order
            scene_batch = owner // b  # [I]
            batch_users = (u - b * torch.arange(-(-u // b), device=self.device)).clamp(max=b)  # [batches]
            present, pos = data.present[rows], data.pos[rows]
            noisy, visible = augment(pos, present, data.noise_std[data.instance_scene[rows]], owner, u, c)
            scored = present
            if c.observed_input:  # an observed scene: the encoder sees what is observed, the loss scores the rest
                observed = observe(present, c.observed_share)
                partial = observed.any(dim=1)  # [I]
                visible = torch.where(partial.unsqueeze(1), visible & observed, visible)
                scored = present & ~observed
                observed_pos = noisy * observed.unsqueeze(2)
            encoder_input = noisy * visible.unsqueeze(2)
            encoder_bias, decoder_bias = attention_bias(visible), attention_bias(present)
            semantic_input = self.semantic_input[data.node_object[rows]]  # [I, N, Din]
            seen = visible.any(dim=1).to(torch.float32)  # [I]
            share = seen / torch.zeros(u, device=self.device).index_add_(0, owner, seen).clamp(min=1.0)[owner]
            node_user = F.one_hot(owner % b, b).to(torch.float32).unsqueeze(1).expand(-1, present.shape[1], -1)  # [I, N, b]
            average = (share.unsqueeze(1) * visible).unsqueeze(2) * node_user  # [I, N, b] node's weight in its user's mean
            weights, kl_weights = model.loss_weights(scored, scene_batch, batch_users)  # [I, N, P], [batches]
            # batch boundaries and each batch's largest scene: one host sync per epoch
            ends = torch.cumsum(counts, 0)[b - 1 :: b].tolist()
            ends += [] if u % b == 0 else [rows.shape[0]]
            lengths = torch.diff(torch.tensor([0] + ends))
            largest = torch.segment_reduce(present.sum(dim=1).cpu().to(torch.float32), "max", lengths=lengths).tolist()
            # every batch as views of the epoch's tensors: one split per tensor, not a few slicing
            # operations per tensor and batch (each costs microseconds; a whole step is ~1 ms)
            width, sizes = present.shape[1], lengths.tolist()
            node_sizes = [size * width for size in sizes]
            node_rows = [t.flatten(0, 1).split_with_sizes(node_sizes) for t in (semantic_input, encoder_input, pos, weights)]
            node_user_rows = node_user.reshape(-1, b).split_with_sizes(node_sizes)  # [S*N, b] per batch
            average_rows = average.reshape(-1, b).T.split_with_sizes(node_sizes, dim=1)  # [b, S*N] per batch
            bias_rows = encoder_bias.split_with_sizes(sizes), decoder_bias.split_with_sizes(sizes)
            if c.observed_input:
                observed_rows = observed.split_with_sizes(sizes)
                observed_pos_rows = observed_pos.flatten(0, 1).split_with_sizes(node_sizes)
            batches = []
            for k, (start, end, users) in enumerate(zip([0] + ends[:-1], ends, batch_users.tolist())):
                n = int(largest[k])
                if n == width:  # no padding to cut off: the views as they are
                    semantic, encoder, target, weight = (rows_[k] for rows_ in node_rows)
                    average_k, node_user_k = average_rows[k], node_user_rows[k]
                    if users < b:  # the last batch
                        average_k, node_user_k = average_k[:users], node_user_k[:, :users]
                    batch = PreparedGraphs(
                        (end - start, n),
                        semantic,
                        encoder,
                        bias_rows[0][k],
                        bias_rows[1][k],
                        average_k,
                        node_user_k,
                        users,
                        *((observed_rows[k], observed_pos_rows[k]) if c.observed_input else ()),
                    )
                    batches.append((batch, target, weight, kl_weights[k]))
                    continue
                cut = (slice(start, end), slice(0, n))  # this batch's scenes, cut to its largest
                batch = PreparedGraphs(
                    (end - start, n),
                    batch_nodes(semantic_input, cut),
                    batch_nodes(encoder_input, cut),
                    encoder_bias[start:end, :n, :n],
                    decoder_bias[start:end, :n, :n],
                    batch_nodes(average[..., :users], cut).T,  # [B, S*n]
                    batch_nodes(node_user[..., :users], cut),  # [S*n, B]
                    users,
                    *((observed[cut], batch_nodes(observed_pos, cut)) if c.observed_input else ()),
                )
                batches.append((batch, batch_nodes(pos, cut), batch_nodes(weights, cut), kl_weights[k]))
        return batches

    def sgd_step(self, grad_scale: float = 1.0) -> None:
        """torch.optim.SGD's update (momentum, no dampening / Nesterov / weight decay) on the one
        flat parameter, without the optimiser's per-call Python machinery; the momentum buffer
        lives in self.optimizer.state so state_dict() and the LR scheduler work unchanged.
        grad_scale: the step uses grad_scale * flat.grad (a clip's factor, see clip_factor)."""
        group = self.optimizer.param_groups[0]
        state = self.optimizer.state[self.flat]
        grad = self.flat.grad
        buf = state.get("momentum_buffer")
        with torch.no_grad():
            if buf is None:
                buf = state["momentum_buffer"] = grad * grad_scale if grad_scale != 1.0 else grad.clone()
            else:
                buf.mul_(group["momentum"]).add_(grad, alpha=grad_scale)
            self.flat.add_(buf, alpha=-group["lr"])

    def clip_factor(self) -> float | torch.Tensor:
        """torch.nn.utils.clip_grad_norm_(max_norm=config.grad_clip)'s factor for the one flat
        gradient: min(1, max_norm / (norm + 1e-6)) - a number on CPU (reading the norm costs
        nothing there, and scaling inside the SGD step saves an operation), a 0-d tensor on an
        accelerator (no host sync)."""
        if self.config.grad_clip is None:
            return 1.0
        norm = torch.linalg.vector_norm(self.flat.grad)  # Tensor.norm is a Python function with many checks
        if self.flat.grad.device.type == "cpu":
            return min(1.0, self.config.grad_clip / (float(norm) + 1e-6))
        return torch.clamp(self.config.grad_clip / (norm + 1e-6), max=1.0)

    def run_epoch(self) -> dict[str, float]:
        model = self.model
        model.train()
        totals = []
        for batch, target, weights, kl_weight in self.epoch_batches():
            if self.gradient is not None:  # writes flat.grad
                totals.append(self.gradient(batch, target, weights, kl_weight))
            else:
                loss, recon, kl, _ = model.loss_terms(batch, target, weights, kl_weight)
                self.flat.grad.zero_()
                loss.backward()
                totals.append(torch.stack([loss, recon, kl]).detach())
            factor = self.clip_factor()
            if isinstance(factor, float):
                self.sgd_step(factor)  # the clip inside the update: SGD on the clipped gradient
            else:
                self.flat.grad.mul_(factor)
                self.sgd_step()
        self.steps += len(totals)
        self.epoch += 1
        loss, recon, kl = torch.stack(totals).mean(dim=0).tolist()  # on an accelerator the only host sync of the epoch
        self.scheduler.step(loss)
        row = {"epoch": self.epoch, "loss": loss, "recon": recon, "kl": kl, "lr": self.optimizer.param_groups[0]["lr"]}
        self.history.append(row)
        return row
