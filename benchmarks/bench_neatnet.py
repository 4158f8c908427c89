"""NeatNet training with the paper's protocol (75 simulated participants, 67 training users, the
four scenes, 2000 epochs, batch of 4 users) - wall time and time per optimisation step - next to
two other formulations of the same network, measured in the same run:

- PyG reference: the way public PyTorch Geometric ports write it - each (user, scene) a `Data`
  graph, a `Batch` collated per optimisation step, sparse `GATConv` over its edge list,
  `global_add_pool` per scene and a scatter-mean per user;
- naive: one forward pass per scene and a Python loop over the users of a batch, as the paper's
  appendix warns against.

The two are timed over fewer epochs and extrapolated. Then a growth table: time per epoch and
peak memory against users, scenes per user and distinct scenes in the population (each point in
a forked process, so its peak memory is its own).

    .venv/bin/python benchmarks/bench_neatnet.py            # print
    .venv/bin/python benchmarks/bench_neatnet.py --write    # also docs/benchmarks.md "NeatNet training"
    .venv/bin/python benchmarks/bench_neatnet.py --epochs 200 --naive-epochs 5 --no-growth   # a quick look
"""

from __future__ import annotations

import argparse
import copy
import multiprocessing
import os
import random
import resource
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch_geometric.data import Batch, Data
from torch_geometric.nn import GATConv, global_add_pool
from torch_geometric.utils import scatter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import model.trainer as mt
from benchmarks.report import replace_section
from model.checkpoint import default_device
from model.neatnet import NeatNet, NeatNetConfig, ObjectTable
from model.train import TrainConfig, train
from model.trainer import Trainer
from sim_scenes.dataset import Dataset, StudyInfo
from sim_scenes.simulated import simulate_dataset

SCENES = ["abstract_1", "abstract_2", "dining", "office"]
# growth grid: (users, scenes per user, distinct scenes in the population)
GROWTH = [
    *((users, 1, 100) for users in (25, 50, 100, 200, 400)),  # more users
    *((100, per_user, 100) for per_user in (2, 4, 8)),  # more scenes per user
    *((100, 1, distinct) for distinct in (4, 25)),  # fewer distinct scenes
    (96, 1, 96),  # as many distinct scenes as users
]


def load() -> str:
    return "%.2f / %.2f / %.2f" % os.getloadavg()


# --- the two reference formulations, sharing NeatNet's weights --------------------------------------


def sparse_gat_like(dense, root) -> GATConv:  # DenseGATConv, Linear | None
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


def full_edges(n: int) -> torch.Tensor:
    """Fully connected edge list of n nodes (GATConv adds the self loops)."""
    src, dst = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    keep = src != dst
    return torch.stack([src[keep], dst[keep]])


class SparseNeatNet(torch.nn.Module):
    """NeatNet's maths with PyG's sparse GATConv; `naive_loss` and `batch_loss` evaluate it."""

    def __init__(self, model: NeatNet):
        super().__init__()
        self.config = model.config
        self.semantic = copy.deepcopy(model.semantic)
        self.enc_gat = sparse_gat_like(model.enc_gat, model.enc_root)
        self.enc_node = copy.deepcopy(model.enc_node)
        self.extractor = copy.deepcopy(model.extractor)
        self.dec_gat = sparse_gat_like(model.dec_gat, model.dec_root)
        self.dec_node = copy.deepcopy(model.dec_node)
        c = self.config
        self.weights = torch.tensor([1.0, 1.0] + [c.yaw_weight] * (c.position_size - 2))

    def sample(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        return mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if self.training else mu

    def naive_loss(
        self, objects: ObjectTable, users: list[list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]]
    ) -> torch.Tensor:
        """users: per user, per scene (object rows [n], noisy input [n, P], clean target [n, P])."""
        squared, kl, coordinates = 0.0, 0.0, 0
        for scenes in users:  # Python loop over users ...
            encodings = []
            for rows, noisy, _ in scenes:  # ... and one encoder pass per scene
                s = self.semantic(objects.rows(rows))
                h = F.elu(self.enc_gat(torch.cat([s, noisy], dim=1), full_edges(len(rows))))
                encodings.append(self.enc_node(h).sum(dim=0))
            mu, logvar = self.extractor(torch.stack(encodings).mean(dim=0)).chunk(2)
            u = self.sample(mu, logvar)
            for rows, _, target in scenes:  # one decoder pass per scene
                s = self.semantic(objects.rows(rows))
                x = torch.cat([s, u.expand(len(rows), -1)], dim=1)
                pred = self.dec_node(F.elu(self.dec_gat(x, full_edges(len(rows)))))
                squared = squared + ((pred - target).pow(2) * self.weights).sum()
                coordinates += 2 * len(rows)
            kl = kl + NeatNet.kl_loss(mu.unsqueeze(0), logvar.unsqueeze(0)).sum()
        return (squared + self.config.beta * kl) / coordinates

    def batch_loss(self, objects: ObjectTable, batch: Batch) -> torch.Tensor:
        """A collated Batch of per-scene graphs (attributes rows, x = noisy input, y = target,
        user = batch-local user of the scene)."""
        s = self.semantic(objects.rows(batch.rows))
        h = self.enc_node(F.elu(self.enc_gat(torch.cat([s, batch.x], dim=1), batch.edge_index)))
        scene = global_add_pool(h, batch.batch)  # [S, G]
        mu, logvar = self.extractor(scatter(scene, batch.user, dim=0, reduce="mean")).chunk(2, dim=1)
        u = self.sample(mu, logvar)
        x = torch.cat([s, u[batch.user[batch.batch]]], dim=1)
        pred = self.dec_node(F.elu(self.dec_gat(x, batch.edge_index)))
        squared = ((pred - batch.y).pow(2) * self.weights).sum()
        return (squared + self.config.beta * NeatNet.kl_loss(mu, logvar).sum()) / (2 * batch.num_nodes)


def user_scenes(trainer: Trainer, noisy: bool = True) -> list[list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]]:
    """Per training user, per arranged scene: (object rows, encoder input, clean target)."""
    data = trainer.data
    sizes = data.present.sum(dim=1).tolist()
    out = []
    for u in range(data.num_users):
        scenes = []
        for i in range(int(data.user_start[u]), int(data.user_start[u + 1])):
            n = sizes[i]
            target = data.pos[i, :n]
            x = target.clone()
            if noisy:
                x[:, :2] += torch.randn(n, 2) * data.noise_std[data.instance_scene[i]]
            scenes.append((data.node_object[i, :n], x, target))
        out.append(scenes)
    return out


def scene_graphs(trainer: Trainer) -> list[list[Data]]:
    """The PyG dataset: per user, one Data per arranged scene (built once, as a Dataset would)."""
    data = trainer.data
    noise = data.noise_std[data.instance_scene].tolist()
    out, i = [], 0
    for scenes in user_scenes(trainer, noisy=False):
        out.append(
            [
                Data(rows=rows, y=target, edge_index=full_edges(len(rows)), num_nodes=len(rows), noise=noise[i + j])
                for j, (rows, _, target) in enumerate(scenes)
            ]
        )
        i += len(scenes)
    return out


def collate(users: list[list[Data]]) -> Batch:
    """A DataLoader-style collate of these users' scene graphs, with the augmentation."""
    graphs = [g for scenes in users for g in scenes]
    for u, scenes in enumerate(users):
        for g in scenes:
            g.user = u
    batch = Batch.from_data_list(graphs)
    x = batch.y.clone()
    x[:, :2] += torch.randn(x.shape[0], 2) * batch.noise[batch.batch].unsqueeze(1)
    batch.x = x
    return batch


def time_reference(trainer: Trainer, epochs: int, pyg: bool) -> tuple[float, float, int]:
    """Wall and CPU seconds and steps of `epochs` epochs of a reference formulation (torch SGD)."""
    net = SparseNeatNet(trainer.model).train()
    optimizer = torch.optim.SGD(net.parameters(), lr=trainer.config.lr, momentum=trainer.config.momentum)
    graphs = scene_graphs(trainer) if pyg else None
    b = trainer.config.batch_users
    steps = 0
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(epochs):
        order = torch.randperm(trainer.data.num_users).tolist()
        scenes = None if pyg else user_scenes(trainer)
        for first in range(0, len(order), b):
            users = order[first : first + b]
            if pyg:
                loss = net.batch_loss(trainer.objects, collate([graphs[u] for u in users]))
            else:
                loss = net.naive_loss(trainer.objects, [scenes[u] for u in users])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            steps += 1
    return time.perf_counter() - start, time.process_time() - cpu, steps


def time_ours(trainer: Trainer, epochs: int) -> tuple[float, float, int]:
    """Wall and CPU seconds and steps of `epochs` epochs of model.trainer (batches built per epoch
    included), timed like the references."""
    steps = trainer.steps
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(epochs):
        trainer.run_epoch()
    return time.perf_counter() - start, time.process_time() - cpu, trainer.steps - steps


def check_same_loss(trainer: Trainer) -> tuple[float, float]:
    """|loss difference| of the naive and the PyG formulation against the batched one, on one
    batch with shared weights (eval mode: u = mu, no noise, no masking)."""
    model = trainer.model.eval()
    ref = SparseNeatNet(model).eval()
    config = trainer.config
    trainer.config = config.replace(position_noise={}, default_position_noise=0.0, node_masking=0.0, scene_masking=0.0)
    trainer.data.noise_std = torch.zeros_like(trainer.data.noise_std)
    torch.manual_seed(0)
    batch, target, weights, kl_weight = trainer.epoch_batches()[0]
    torch.manual_seed(0)
    users = torch.randperm(trainer.data.num_users)[: config.batch_users].tolist()
    with torch.no_grad():
        fast = float(model.loss_terms(batch, target, weights, kl_weight)[0])
        scenes = user_scenes(trainer, noisy=False)
        naive = float(ref.naive_loss(trainer.objects, [scenes[u] for u in users]))
        graphs = scene_graphs(trainer)
        torch.manual_seed(0)
        pyg = float(ref.batch_loss(trainer.objects, collate([graphs[u] for u in users])))
    trainer.config = config
    model.train()
    return abs(fast - naive), abs(fast - pyg)


# --- the batched formulation (model.trainer) -------------------------------------------------------


def phase_profile(trainer: Trainer, epochs: int) -> dict[str, float]:
    """Wall ms per optimisation step spent building batches, in the loss and its gradient (one
    call of the hand-written gradient, model/neatnet_grad.py) and in the update (clip + SGD)."""
    totals = {"batches": 0.0, "loss and gradient": 0.0, "update": 0.0}
    steps = 0
    trainer.model.train()
    for _ in range(epochs):
        t = time.perf_counter()
        batches = trainer.epoch_batches()
        totals["batches"] += time.perf_counter() - t
        for batch, target, weights, kl_weight in batches:
            t0 = time.perf_counter()
            trainer.gradient(batch, target, weights, kl_weight)
            t1 = time.perf_counter()
            trainer.sgd_step(trainer.clip_factor())
            totals["loss and gradient"] += t1 - t0
            totals["update"] += time.perf_counter() - t1
            steps += 1
    return {k: 1000 * v / steps for k, v in totals.items()}


def autograd_phases(trainer: Trainer, epochs: int) -> dict[str, float]:
    """Wall ms per step of the same batches' forward and backward through autograd
    (NeatNet.loss_terms + backward, what a step was before the hand-written gradient), no update."""
    totals = {"forward": 0.0, "backward": 0.0}
    steps = 0
    trainer.model.train()
    for _ in range(epochs):
        for batch, target, weights, kl_weight in trainer.epoch_batches():
            t0 = time.perf_counter()
            loss, *_ = trainer.model.loss_terms(batch, target, weights, kl_weight)
            t1 = time.perf_counter()
            trainer.flat.grad.zero_()
            loss.backward()
            totals["forward"] += t1 - t0
            totals["backward"] += time.perf_counter() - t1
            steps += 1
    return {k: 1000 * v / steps for k, v in totals.items()}


def gradient_gap(trainer: Trainer) -> float:
    """Largest |hand-written gradient - autograd's| over the largest |autograd gradient| entry,
    on one training batch with the same reparametrisation noise (float32)."""
    batch, target, weights, kl_weight = trainer.epoch_batches()[0]
    trainer.model.train()
    torch.manual_seed(0)
    trainer.gradient(batch, target, weights, kl_weight)
    mine = trainer.flat.grad.clone()
    trainer.flat.grad.zero_()
    torch.manual_seed(0)
    trainer.model.loss_terms(batch, target, weights, kl_weight)[0].backward()
    return float((mine - trainer.flat.grad).abs().max() / trainer.flat.grad.abs().max())


def capture_trainer(dataset: Dataset, config: NeatNetConfig, train_ids: list[str] | None = None) -> Trainer:
    """A Trainer set up exactly as model.train.train sets it up (one epoch run). Without the
    example-noise estimate that train() runs after the epochs (a latent fit of every training
    user, for inference's example shrinkage): it does not change training, and its memory would
    otherwise be the growth table's peak."""

    captured: dict[str, Trainer] = {}
    original = mt.Trainer.run_epoch

    def spy(self: Trainer) -> dict:
        captured["trainer"] = self
        return original(self)

    mt.Trainer.run_epoch = spy
    try:
        train(dataset, TrainConfig(config.replace(epochs=1, example_shrinkage=False), train_ids=train_ids, seed=0, threads=1))
    finally:
        mt.Trainer.run_epoch = original
    return captured["trainer"]


# --- growth -----------------------------------------------------------------------------------------


def growth_dataset(population: Dataset, users: int, per_user: int, distinct: int, seed: int = 0) -> Dataset:
    """`users` of `population`, each arranging `per_user` scenes drawn from `distinct` copies of the
    four scenes (copy j of scene j mod 4, its own id and objects): each copy's arrangement is the
    user's arrangement of the original."""
    rng = random.Random(seed)
    originals = {s.id: s for s in population.scenes}
    copies = [
        originals[SCENES[j % 4]].model_copy(update={"id": f"{SCENES[j % 4].replace('_', '-')}-copy{j}"}) for j in range(distinct)
    ]
    participants = []
    for p in population.participants[:users]:
        mine = {a.scene: a for a in p.arrangements}
        chosen = rng.sample(range(distinct), min(per_user, distinct))
        participants.append(
            p.model_copy(
                update={"arrangements": [mine[SCENES[j % 4]].model_copy(update={"scene": copies[j].id}) for j in chosen]}
            )
        )
    return Dataset(study=StudyInfo(name="growth", scenes=[c.id for c in copies]), scenes=copies, participants=participants)


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def measure_epochs(dataset: Dataset, config: NeatNetConfig, epochs: int, out) -> None:  # a Queue
    """In a forked child: build the trainer (all users train), time `epochs` epochs; put
    (instances, steps per epoch, wall s / epoch, CPU s / epoch, peak MB above the fork)."""
    before = rss_mb()
    trainer = capture_trainer(dataset, config, [p.id for p in dataset.participants])
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(epochs):
        trainer.run_epoch()
    wall, cpu = (time.perf_counter() - start) / epochs, (time.process_time() - cpu) / epochs
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - before
    out.put((trainer.data.num_instances, len(trainer.epoch_batches()), wall, cpu, peak))


def in_child(dataset: Dataset, config: NeatNetConfig, epochs: int) -> tuple:
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=measure_epochs, args=(dataset, config, epochs, queue))
    child.start()
    result = queue.get()
    child.join()
    return result


def interleaved(datasets: list[Dataset], config: NeatNetConfig, rounds: int, epochs: int, out) -> None:  # a Queue
    """In a forked child: a trainer per dataset, then `rounds` times `epochs` epochs of each in
    turn; put each dataset's median CPU seconds per epoch and per arranged scene (a change of the
    machine's load hits all of them alike)."""
    trainers = [capture_trainer(d, config, [p.id for p in d.participants]) for d in datasets]
    times: list[list[float]] = [[] for _ in trainers]
    for _ in range(rounds):
        for trainer, spent in zip(trainers, times):
            cpu = time.process_time()
            for _ in range(epochs):
                trainer.run_epoch()
            spent.append((time.process_time() - cpu) / epochs)
    out.put([sorted(t)[len(t) // 2] / trainer.data.num_instances for trainer, t in zip(trainers, times)])


def paper_point(paper: Dataset, paper_ids: list[str]) -> Dataset:
    """The paper protocol's training users and scenes, as a growth point (the same scenes under new ids)."""
    point = growth_dataset(paper, len(paper.participants), 4, 4)
    return point.model_copy(update={"participants": [p for p in point.participants if p.id in set(paper_ids)]})


def goal_ratio(
    population: Dataset, paper: Dataset, paper_ids: list[str], config: NeatNetConfig, rounds: int = 5
) -> tuple[float, float]:
    """CPU per arranged scene, (paper protocol, 96 single-scene users of 96 scenes), timed in turns in one process."""
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(
        target=interleaved,
        args=([paper_point(paper, paper_ids), growth_dataset(population, 96, 1, 96)], config, rounds, 3, queue),
    )
    child.start()
    result = queue.get()
    child.join()
    return result[0], result[1]


def growth_table(population: Dataset, paper: Dataset, paper_ids: list[str], config: NeatNetConfig, epochs: int) -> list[str]:
    rows = [("paper protocol (67 users x the 4 scenes)", in_child(paper_point(paper, paper_ids), config, epochs))]
    for users, per_user, distinct in GROWTH:
        rows.append(
            (
                f"{users} users x {per_user} of {distinct} scenes",
                in_child(growth_dataset(population, users, per_user, distinct), config, epochs),
            )
        )
    ref = rows[0][1][3] / rows[0][1][0]  # CPU s per arranged scene, paper protocol
    lines = [
        "| population | arranged scenes | steps / epoch | epoch wall (CPU) | CPU per arranged scene | vs paper protocol | peak memory |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, (instances, steps, wall, cpu, peak) in rows:
        lines.append(
            f"| {name} | {instances} | {steps} | {wall * 1000:.1f} ms ({cpu * 1000:.1f} ms) | "
            f"{cpu / instances * 1e6:.0f} us | {cpu / instances / ref:.2f}x | {peak:.0f} MB |"
        )
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", action="store_true", help="write the docs/benchmarks.md section")
    parser.add_argument("--epochs", type=int, default=2000, help="batched training epochs (default: the paper's 2000)")
    parser.add_argument("--naive-epochs", type=int, default=20, help="naive and PyG epochs timed, then extrapolated (default 20)")
    parser.add_argument(
        "--ours-epochs", type=int, default=50, help="batched epochs timed before and after the references (default 50)"
    )
    parser.add_argument("--growth-epochs", type=int, default=5, help="epochs timed per growth point (default 5)")
    parser.add_argument("--no-growth", action="store_true", help="skip the growth table")
    args = parser.parse_args()

    torch.set_num_threads(1)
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
    naive_gap, pyg_gap = check_same_loss(trainer)
    grad_gap = gradient_gap(trainer)
    phases = phase_profile(trainer, 10)
    through_autograd = autograd_phases(trainer, 10)
    # interleaved (ours, PyG, naive, ours) so that a change of the machine's load hits all of them
    first = time_ours(trainer, args.ours_epochs)
    refs = {name: time_reference(trainer, args.naive_epochs, pyg) for name, pyg in (("pyg", True), ("naive", False))}
    second = time_ours(trainer, args.ours_epochs)
    ours = tuple(a + b for a, b in zip(first, second))
    ours_step, ours_cpu_step = ours[0] / ours[2], ours[1] / ours[2]
    load_refs = load()
    population = simulate_dataset("growth", SCENES, 400, seed=1)[0]
    growth = [] if args.no_growth else growth_table(population, dataset, result.split.train, config, args.growth_epochs)
    paper_scene, single_scene = goal_ratio(population, dataset, result.split.train, config) if not args.no_growth else (0.0, 0.0)
    load_after = load()

    final = result.history[-1]
    rows = []
    for label, key in (
        ("PyG reference: a `Batch` of per-scene graphs, sparse `GATConv`", "pyg"),
        ("naive: a pass per scene, loop over users", "naive"),
    ):
        wall, cpu_ref, steps = refs[key]
        rows.append(
            f"| {label} | {args.naive_epochs} | {wall:.1f} s ({cpu_ref:.1f} s) | {wall / steps * 1000:.2f} ms "
            f"({cpu_ref / steps * 1000:.2f} ms) | {wall / steps * result.steps * 2000 / max(args.epochs, 1):.0f} s "
            f"(extrapolated) | {wall / steps / ours_step:.1f}x ({cpu_ref / steps / ours_cpu_step:.1f}x) |"
        )
    body = [
        f"Command: `.venv/bin/python benchmarks/bench_neatnet.py {' '.join(sys.argv[1:])}` (simulated study, 75 participants, seed 0, "
        f"split 67/8, scenes {', '.join(SCENES)}; the real-scene preset: SGD momentum 0.9, lr 0.08, ReduceLROnPlateau "
        f"0.5/100/80, batch 4 users, position noise, latent 2; {len(trainer.data.participant_ids)} training users = "
        f"{result.steps // max(args.epochs, 1)} optimisation steps per epoch; device {device}, torch "
        f"{torch.__version__}, 1 CPU thread).",
        f"Load average (1/5/15 min) before: {load_before}; after the main run: {load_mid}; after the reference rows: "
        f"{load_refs}; at the end: {load_after} (2 cores shared with other work - wall times grow with the load; "
        "CPU times are steadier).",
        "",
        "| formulation | epochs timed | wall time (CPU time) | per optimisation step, wall (CPU) | full protocol, 2000 epochs | ours is faster by, wall (CPU) |",
        "|---|---|---|---|---|---|",
        f"| batched supergraph (model.trainer) | {args.epochs} | {result.seconds:.1f} s ({cpu_s:.1f} s) | "
        f"{per_step * 1000:.2f} ms ({cpu_per_step * 1000:.2f} ms) | "
        f"**{result.seconds * 2000 / max(args.epochs, 1):.1f} s**{'' if args.epochs == 2000 else ' (extrapolated)'} | |",
        f"| the same, timed like the references (2 x {args.ours_epochs} epochs, before and after them) | {2 * args.ours_epochs} | "
        f"{ours[0]:.1f} s ({ours[1]:.1f} s) | **{ours_step * 1000:.2f} ms ({ours_cpu_step * 1000:.2f} ms)** | | 1.0x |",
        *rows,
        "",
        "The full-protocol wall time of the first row includes setup (training tensors, word vectors, model); the "
        "speed-ups compare per-step times measured the same way (epochs of the training loop, batch building included). All three "
        f"compute the same loss (|difference| from the batched one on one batch with shared weights, u = mu: naive "
        f"{naive_gap:.1e}, PyG {pyg_gap:.1e}). Final epoch of the main run: loss {final['loss']:.4f}, recon "
        f"{final['recon']:.4f}, KL {final['kl']:.2f}, lr {final['lr']:.3g}. Our row computes the gradient by hand "
        f"(model/neatnet_grad.py); on one training batch it differs from autograd's by at most {grad_gap:.1e} of the "
        "largest gradient entry (float32; float64 tests: 1e-10). Goals: at least 3x the PyG row and 20x the naive row.",
        "",
        "Where a batched step's time goes (10 epochs, wall ms per step): "
        + ", ".join(f"{k} {v:.3f}" for k, v in phases.items())
        + f" (sum {sum(phases.values()):.3f}); the same batches' loss and gradient through autograd (loss_terms + "
        "backward, as the step was computed before): "
        + ", ".join(f"{k} {v:.3f}" for k, v in through_autograd.items())
        + f" (sum {sum(through_autograd.values()):.3f}).",
    ]
    if growth:
        body += [
            "",
            "### Growth",
            "",
            f"Time per epoch and peak memory of the training (resident, above the forked parent) against users, scenes per user and "
            f"distinct scenes (copies of the four scenes with their own ids and objects; {args.growth_epochs} epochs per "
            "point, all users train, the same preset; each point in its own forked process). A batch holds only the "
            "scenes its users arranged, padded to its own largest scene, and the semantic extractor runs on the batch's "
            "nodes, so the cost follows the arranged scenes, not users x distinct scenes. Goal: 96 single-scene users "
            "(96 distinct scenes) within 2x of the paper protocol's CPU time per arranged scene.",
            "",
            *growth,
            "",
            "The goal's ratio timed in turns in one process (5 rounds of 3 epochs each, medians; a load change hits both): "
            f"paper protocol {paper_scene * 1e6:.0f} us, 96 users x 1 of 96 scenes {single_scene * 1e6:.0f} us of CPU per "
            f"arranged scene: **{single_scene / paper_scene:.2f}x**.",
        ]
    text = "\n".join(body)
    print(text)
    if args.write:
        replace_section("NeatNet training", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
