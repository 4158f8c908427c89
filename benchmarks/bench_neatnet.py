"""NeatNet training with the paper's protocol (75 simulated participants, 67 training users, the
four scenes, 2000 epochs, batch of 4 users) - wall time and time per optimisation step - next to
a NAIVE formulation of the same network measured in the same run: one forward pass per scene
(PyG's sparse GATConv on each scene's edge list) and a Python loop over the users of a batch, as
the paper's appendix warns against. The naive one is timed over fewer epochs and extrapolated.

    .venv/bin/python benchmarks/bench_neatnet.py            # print
    .venv/bin/python benchmarks/bench_neatnet.py --write    # also docs/benchmarks.md "NeatNet training"
    .venv/bin/python benchmarks/bench_neatnet.py --epochs 200 --naive-epochs 5   # a quick look
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch_geometric.nn import GATConv

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from model.neatnet import NeatNet, NeatNetConfig  # noqa: E402
from model.checkpoint import default_device  # noqa: E402
from model.train import TrainConfig, train  # noqa: E402
from model.trainer import Trainer  # noqa: E402
from sim_scenes.simulated import simulate_dataset  # noqa: E402

SCENES = ["abstract_1", "abstract_2", "dining", "office"]


def load() -> str:
    return "%.2f / %.2f / %.2f" % os.getloadavg()


# --- the naive formulation ------------------------------------------------------------------------


def sparse_gat_like(dense, root) -> GATConv:  # noqa: ANN001 - DenseGATConv, Linear | None
    """A PyG GATConv with the same weights as NeatNet's DenseGATConv (+ residual)."""
    gat = GATConv(dense.in_channels, dense.out_channels, heads=1, residual=root is not None, add_self_loops=True)
    with torch.no_grad():
        gat.lin.weight.copy_(dense.lin.weight)
        gat.att_src.copy_(dense.att_src.view(1, 1, -1))
        gat.att_dst.copy_(dense.att_dst.view(1, 1, -1))
        gat.bias.copy_(dense.bias)
        if root is not None:
            gat.res.weight.copy_(root.weight)
    return gat


class NaiveNeatNet(torch.nn.Module):
    """NeatNet's maths, evaluated scene by scene and user by user."""

    def __init__(self, model: NeatNet):
        super().__init__()
        self.config = model.config
        self.semantic = copy.deepcopy(model.semantic)
        self.enc_gat = sparse_gat_like(model.enc_gat, model.enc_root)
        self.enc_node = copy.deepcopy(model.enc_node)
        self.extractor = copy.deepcopy(model.extractor)
        self.dec_gat = sparse_gat_like(model.dec_gat, model.dec_root)
        self.dec_node = copy.deepcopy(model.dec_node)

    @staticmethod
    def edges(n: int) -> torch.Tensor:
        """Fully connected edge list of n nodes (GATConv adds the self loops)."""
        src, dst = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
        keep = src != dst
        return torch.stack([src[keep], dst[keep]])

    def loss(self, objects, users: list[list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]]) -> torch.Tensor:  # noqa: ANN001
        """users: per user, per scene (object rows [n], noisy input [n, P], clean target [n, P])."""
        c = self.config
        weights = torch.tensor([1.0, 1.0] + [c.yaw_weight] * (c.position_size - 2))
        squared, kl, coordinates = 0.0, 0.0, 0
        for scenes in users:  # Python loop over users ...
            encodings = []
            for rows, noisy, _ in scenes:  # ... and one encoder pass per scene
                s = self.semantic.out(F.leaky_relu(self._semantic_hidden(objects, rows), 0.2))
                h = F.elu(self.enc_gat(torch.cat([s, noisy], dim=1), self.edges(len(rows))))
                encodings.append(self.enc_node(h).sum(dim=0))
            mu, logvar = self.extractor(torch.stack(encodings).mean(dim=0)).chunk(2)
            u = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if self.training else mu
            for rows, _, target in scenes:  # one decoder pass per scene
                s = self.semantic.out(F.leaky_relu(self._semantic_hidden(objects, rows), 0.2))
                x = torch.cat([s, u.expand(len(rows), -1)], dim=1)
                pred = self.dec_node(F.elu(self.dec_gat(x, self.edges(len(rows)))))
                squared = squared + ((pred - target).pow(2) * weights).sum()
                coordinates += 2 * len(rows)
            kl = kl + NeatNet.kl_loss(mu.unsqueeze(0), logvar.unsqueeze(0)).sum()
        return (squared + c.beta * kl) / coordinates

    def _semantic_hidden(self, objects, rows: torch.Tensor) -> torch.Tensor:  # noqa: ANN001
        real = objects.is_real[rows].unsqueeze(1)
        return torch.where(real, self.semantic.word_in(objects.words[rows]), self.semantic.feature_in(objects.features[rows]))


def naive_batches(trainer: Trainer) -> list[list[list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]]]:
    """One epoch in the naive layout: shuffled users, per user a list of per-scene tensors."""
    data, c = trainer.data, trainer.config
    order = torch.randperm(data.num_users).tolist()
    epoch = []
    for start in range(0, len(order), c.batch_users):
        batch = []
        for u in order[start : start + c.batch_users]:
            scenes = []
            for k in range(len(data.scene_ids)):
                n = int(data.present[u, k].sum())
                if n == 0:
                    continue
                target = data.pos[u, k, :n]
                noisy = target.clone()
                noisy[:, :2] += torch.randn(n, 2) * data.noise_std[k]
                scenes.append((data.node_object[u, k, :n], noisy, target))
            batch.append(scenes)
        epoch.append(batch)
    return epoch


def time_naive(trainer: Trainer, epochs: int) -> tuple[float, float, int]:
    naive = NaiveNeatNet(trainer.model).train()
    optimizer = torch.optim.SGD(naive.parameters(), lr=trainer.config.lr, momentum=trainer.config.momentum)
    steps = 0
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(epochs):
        for batch in naive_batches(trainer):
            loss = naive.loss(trainer.objects, batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            steps += 1
    return time.perf_counter() - start, time.process_time() - cpu, steps


def check_same_loss(trainer: Trainer) -> float:
    """The naive and the batched formulation give the same loss (eval mode: u = mu, no noise)."""
    model = trainer.model.eval()
    naive = NaiveNeatNet(model).eval()
    batch, target, weights, kl_weight = trainer.epoch_batches()[0]
    fast = model.loss_terms(trainer.objects, batch, target, weights, kl_weight)[0]
    # the same users, rebuilt per scene from the batch's own tensors
    n = batch.shape[1]
    rows = batch.node_onehot.argmax(dim=1).view(-1, n)
    present = torch.isfinite(batch.decoder_bias[:, :, 0]) & (weights.view(-1, n, weights.shape[1])[..., 0] > 0)
    clean = target.view(-1, n, target.shape[1])
    k = len(trainer.data.scene_ids)
    users = []
    for u in range(batch.num_users):
        scenes = []
        for j in range(u * k, (u + 1) * k):
            m = int(present[j].sum())
            if m:
                scenes.append((rows[j, :m], clean[j, :m], clean[j, :m]))
        users.append(scenes)
    slow = naive.loss(trainer.objects, users)
    model.train()
    return abs(float(fast.detach()) - float(slow.detach()))


# --- the batched formulation (model.trainer) -------------------------------------------------------


def phase_profile(trainer: Trainer, epochs: int) -> dict[str, float]:
    """Wall ms per optimisation step spent building batches, in forward, backward and update."""
    totals = dict(batches=0.0, forward=0.0, backward=0.0, update=0.0)
    steps = 0
    trainer.model.train()
    for _ in range(epochs):
        t = time.perf_counter()
        batches = trainer.epoch_batches()
        totals["batches"] += time.perf_counter() - t
        for batch, target, weights, kl_weight in batches:
            t0 = time.perf_counter()
            loss, *_ = trainer.model.loss_terms(trainer.objects, batch, target, weights, kl_weight)
            t1 = time.perf_counter()
            trainer.flat.grad.zero_()
            loss.backward()
            t2 = time.perf_counter()
            trainer.sgd_step()
            totals["forward"] += t1 - t0
            totals["backward"] += t2 - t1
            totals["update"] += time.perf_counter() - t2
            steps += 1
    return {k: 1000 * v / steps for k, v in totals.items()}


def capture_trainer(dataset, config: NeatNetConfig) -> Trainer:  # noqa: ANN001
    """A Trainer set up exactly as model.train.train sets it up (one epoch run)."""
    import model.trainer as mt

    captured: dict[str, Trainer] = {}
    original = mt.Trainer.run_epoch

    def spy(self: Trainer) -> dict:
        captured["trainer"] = self
        return original(self)

    mt.Trainer.run_epoch = spy
    try:
        train(dataset, TrainConfig(config.replace(epochs=1), seed=0, threads=1))
    finally:
        mt.Trainer.run_epoch = original
    return captured["trainer"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", action="store_true", help="write the docs/benchmarks.md section")
    parser.add_argument("--epochs", type=int, default=2000, help="batched training epochs (default: the paper's 2000)")
    parser.add_argument("--naive-epochs", type=int, default=20, help="naive epochs timed, then extrapolated (default 20)")
    parser.add_argument("--thread-epochs", type=int, default=100, help="epochs per run of the 1-vs-2-thread comparison")
    args = parser.parse_args()

    device = default_device()
    load_before = load()
    dataset, _ = simulate_dataset("bench", SCENES, 75, seed=0)
    config = NeatNetConfig.preset("real", epochs=args.epochs)  # mixed kinds: training's preset is "real"

    cpu = time.process_time()
    result = train(dataset, TrainConfig(config, seed=0, threads=1, device=str(device)))
    cpu_s = time.process_time() - cpu
    per_step, cpu_per_step = result.seconds / result.steps, cpu_s / result.steps
    load_mid = load()

    trainer = capture_trainer(dataset, config)
    torch.set_num_threads(1)
    loss_gap = check_same_loss(trainer)
    phases = phase_profile(trainer, 10)
    naive_s, naive_cpu_s, naive_steps = time_naive(trainer, args.naive_epochs)
    naive_per_step, naive_cpu_per_step = naive_s / naive_steps, naive_cpu_s / naive_steps
    naive_full = naive_per_step * result.steps

    threads = {}
    for n in (1, 2):
        r = train(dataset, TrainConfig(config.replace(epochs=args.thread_epochs), seed=0, threads=n, device=str(device)))
        threads[n] = r.seconds / r.steps
    load_after = load()

    final = result.history[-1]
    body = [
        "Command: `.venv/bin/python benchmarks/bench_neatnet.py --write` (simulated study, 75 participants, seed 0, "
        f"split 67/8, scenes {', '.join(SCENES)}; the real-scene preset: SGD momentum 0.9, lr 0.08, ReduceLROnPlateau "
        f"0.5/100/80, batch 4 users, position noise, latent 2; {len(trainer.data.participant_ids)} training users = "
        f"{result.steps // max(args.epochs, 1)} optimisation steps per epoch; device {device}, torch "
        f"{torch.__version__}, 1 CPU thread).",
        f"Load average (1/5/15 min) before: {load_before}; after the main run: {load_mid}; at the end: {load_after} "
        "(2 cores shared with other engineers' work - wall times grow with the load).",
        "",
        "| formulation | epochs timed | wall time (CPU time) | per optimisation step, wall (CPU) | full protocol, 2000 epochs |",
        "|---|---|---|---|---|",
        f"| batched supergraph (model.trainer) | {args.epochs} | {result.seconds:.1f} s ({cpu_s:.1f} s) | "
        f"{per_step * 1000:.2f} ms ({cpu_per_step * 1000:.2f} ms) | "
        f"**{result.seconds * 2000 / max(args.epochs, 1):.1f} s**{'' if args.epochs == 2000 else ' (extrapolated)'} |",
        f"| naive: a pass per scene, loop over users | {args.naive_epochs} | {naive_s:.1f} s ({naive_cpu_s:.1f} s) | "
        f"{naive_per_step * 1000:.2f} ms ({naive_cpu_per_step * 1000:.2f} ms) | "
        f"{naive_full * 2000 / max(args.epochs, 1):.0f} s (extrapolated from {args.naive_epochs} epochs) |",
        "",
        f"Speed-up of the batched formulation: **{naive_per_step / per_step:.1f}x** per step in wall time "
        f"({naive_cpu_per_step / cpu_per_step:.1f}x in CPU time). The full-protocol wall time includes setup "
        "(training tensors, word vectors, model). Both formulations compute the same "
        f"loss (|difference| {loss_gap:.1e} on one batch with shared weights, u = mu). Final epoch of the main run: "
        f"loss {final['loss']:.4f}, recon {final['recon']:.4f}, KL {final['kl']:.2f}, lr {final['lr']:.3g}.",
        "",
        "Where a batched step's time goes (10 epochs, wall ms per step): "
        + ", ".join(f"{k} {v:.3f}" for k, v in phases.items())
        + f" (sum {sum(phases.values()):.3f}).",
        f"Threads: {threads[1] * 1000:.2f} ms per step with 1 CPU thread, {threads[2] * 1000:.2f} ms with 2 "
        f"({args.thread_epochs}-epoch runs): the graphs are too small for intra-op parallelism to pay, so training "
        "uses 1 thread (`TrainConfig(threads=1)`, `tidysim train --threads`).",
    ]
    text = "\n".join(body)
    print(text)
    if args.write:
        from benchmarks.report import replace_section

        replace_section("NeatNet training", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
