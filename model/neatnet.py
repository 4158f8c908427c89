"""NeatNet: a graph VAE that learns a user's tidying preferences (Kapelyukh & Johns, CoRL 2021).

One readable file: the config dataclass and the network. Data preparation (dense padded scene
tensors, normalisation, masking) lives in model/data.py, training in model/train.py.

Layout. A batch holds S scenes (of several users) padded to N nodes each: the "supergraph" of
the paper as a dense [S, N, ...] tensor plus boolean node masks - every scene is a fully
connected graph among its real nodes, there are no edges between scenes. On CPU this is far
faster than sparse edge lists for graphs of ~10 nodes (see docs/benchmarks.md). `scene_user`
[S] maps each scene to its user in the batch. `prepare` turns that, once per batch and without
autograd, into attention masks and matrices, so that pooling + per-user averaging and the
user -> node lookup are single matrix products: no Python loop over users, scenes or nodes.
Node-wise layers work on [S * N, F] rows; only attention uses [S, N, N].

    objects   --semantic extractor (FC)-->  s  [O, Ds]   (one row per distinct object)
    encoder:  x_i = s_i || p_i  -> GAT -> ELU -> Linear (node-wise) -> add-pool per scene [S, G]
              -> mean over each user's scenes [U, G] -> FC, LeakyReLU(0.2), FC -> mu, logvar [U, L]
    decoder:  x_i = s_i || u [|| c_i] -> GAT -> ELU -> FC, LeakyReLU(0.2), FC (node-wise) -> p_hat [S, N, P]
    context:  c_i (observed_input): what the node sees of the scene's observed objects - heads
              of learnt name similarity, weighed by how well each places the observed objects
              themselves, give a mixture over the observed positions; c_i holds its densest place
              (the mode), and p_hat is the mode where a gate trusts it, else the decoder's [M, C]

Positions p are normalised (x, y) and, with `predict_yaw`, (sin yaw, cos yaw): P = 4 or 2.
Graphs include self loops (PyG GATConv's default), so a node attends to itself and to every
other visible node of its scene.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any, Callable, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

if TYPE_CHECKING:
    from torch_geometric.nn import DenseGATConv

from sim_scenes.schema import FEATURE_NAMES

SceneKind = Literal["abstract", "real"]
LATENT_GRID = 21  # points per axis of the search over the prior, [-3, 3]
LATENT_LR = 0.05  # Adam step of the fit that follows
FIT_ROWS = 1 << 17  # node rows decoded at once by the search (candidates x the examples' nodes)


@dataclass
class NeatNetConfig:
    """Everything that defines a NeatNet run. Defaults = the paper's "real scenes" settings;
    `NeatNetConfig.preset(kind)` gives the per-kind values of the appendix."""

    kind: SceneKind = "real"
    # --- network sizes (appendix "Hyperparameter Settings") ---
    word_dim: int = 50  # input size for real objects: the word-vector dimension
    feature_dim: int = len(FEATURE_NAMES)  # input size for abstract objects: semantic_features()
    semantic_hidden: int = 32
    semantic_dim: int = 16  # s_i
    encoder_gat_dim: int = 24
    graph_dim: int = 24  # graph encoding: 20 abstract, 24 real
    extractor_hidden: int = 16  # user-preference extractor's hidden FC layer
    latent_dim: int = 2  # u; 2 makes the user space plottable (paper's figure)
    decoder_gat_dim: int = 32
    decoder_hidden: int = 32
    gat_heads: int = 1
    # GAT with a residual (root) weight, as PyG GATConv(residual=True): h_i = GAT(x)_i + W_r x_i.
    # Without it a fully connected GAT starts as a mean over the scene (uniform attention), every
    # node gets the same features and training sits on long plateaus; see docs/model.md.
    gat_residual: bool = True
    predict_yaw: bool = True  # extension named by the paper: also predict (sin, cos) of yaw
    # --- loss ---
    beta: float = 0.01  # abstract and real (the paper: 0.08 abstract; docs/model.md, "Abstract scenes")
    yaw_weight: float = 0.1  # (sin, cos) squared error weight relative to position error
    # How the KL term is weighed against the squared error (docs/model.md, "Loss"):
    # "per_coordinate" (default): the paper's objective per user - squared error summed over all
    #   of the user's objects and coordinates + beta * KL - summed over the batch and divided by the
    #   batch's number of (x, y) coordinates (a constant rescale, so the appendix learning rates
    #   apply to our normalised coordinates).
    # "per_user": mean squared error per coordinate + beta * mean KL per user. That weighs the KL
    #   ~2 x objects x scenes times more; the posterior collapses to handedness only.
    kl_reduction: str = "per_coordinate"
    # --- optimisation ---
    epochs: int = 2000
    batch_users: int = 4
    lr: float = 0.08  # 0.10 abstract, 0.08 real, 0.12 with node masking
    momentum: float = 0.9
    lr_factor: float = 0.5
    lr_patience: int = 100
    lr_cooldown: int = 80
    # Largest L2 norm of a step's gradient (None: no clipping). A rare batch of badly encoded
    # users has a gradient ~50x the usual; momentum 0.9 turns it into a step of lr * |g| / 0.1
    # and the run diverges (docs/model.md, "Divergence"). Healthy steps stay below ~1.5.
    grad_clip: float | None = 1.0
    # --- abstract objects' features (semantic_features: sizes in metres, colour and shape in 0..1) ---
    # With normalise_features, standardised per feature over the training objects: sizes differ by
    # 2 cm between the objects a person orders in a line, colour and shape by ~1, so raw features
    # leave size order - what places an object within its line - nearly invisible to the first
    # layer. Together with the abstract preset's beta 0.01 this is what lifts the abstract-scene
    # underfit (docs/model.md, "Abstract scenes"); real objects do not use features, so real scenes
    # are unchanged. feature_shift / feature_scale are fitted by training.
    normalise_features: bool = True
    feature_shift: list[float] | None = None
    feature_scale: list[float] | None = None
    # --- augmentation (std in normalised units: 1 = max distance from the scene centre) ---
    position_noise: dict[str, float] = field(default_factory=lambda: {"dining": 0.02, "office": 0.05})
    default_position_noise: float = 0.02  # scenes matching no key of position_noise (substring of the id)
    node_masking: float = 0.0  # 0.1 for the new-object task
    scene_masking: float = 0.0  # 0.2 for the new-scene task
    # --- inference of a user's u from their examples ---
    # 0: the encoder's posterior mean (the paper). N > 0: u that best explains the examples through
    # the decoder (the loss's own squared error + beta * the prior's -log density), searched on a
    # grid over the prior (latent_dim <= 2) and from the posterior mean, then N Adam steps. The
    # encoder's mean is one amortised guess; for a held-out user on the abstract scenes it lands
    # between the small clusters of line-ups (docs/model.md, "Abstract scenes").
    latent_fit_steps: int = 0
    # With latent_fit_steps: also read the person's (x, y) offset off each example - the decoded
    # example is compared after moving it onto the example (its mean residual), and a prediction
    # for a scene the user gave an example of is moved by that example's offset.
    fit_offset: bool = False
    # With latent_fit_steps: a prediction of a scene the user gave an example of blends the decoded
    # scene (what similar training users do) with the example itself (one noisy observation of
    # this user): positive-part James-Stein shrinkage of the example towards the decode
    # (`shrinkage_gain`). An example the decode explains up to the placement noise of training
    # users' own examples (`example_noise`) gets the decode; one far beyond it - an arrangement
    # the decoder cannot reproduce - moves the prediction towards the example (docs/model.md,
    # "Abstract scenes", point 4).
    example_shrinkage: bool = True
    # scene id -> squared (x, y) residual of training users' examples from their fitted decodes, per
    # residual degree of freedom (normalised units; the median over the users); set by training.
    example_noise: dict[str, float] | None = None
    # --- what the robot sees: objects of the target scene already in place ---
    # The decoder's graph holds the observed objects with their positions and the objects to place
    # without. `context_heads` learnt similarities of the names (cosines of linear projections of
    # their input vectors) each give a mixture over the observed objects; a head's leave-one-out fit
    # on the observed objects themselves says whether this person sorts by that notion of similar,
    # and weighs it. Trained by the likelihood of the true positions under that mixture (a Gaussian
    # of `context_sigma` at each observed object), the answer moves toward the mixture's densest
    # place by a gate on how well it explains the scene. Off in the paper's network, in checkpoints
    # from before it and in the presets, on for a study where each participant arranged a scene of
    # their own (model.train.OWN_SCENES); `--set observed_input=true|false` chooses.
    observed_input: bool = False
    context_heads: int = 8
    context_dim: int = 16  # projection size per head
    context_sigma: float = 0.08  # normalised units: the spread of a place around an observed object
    # a head's fit is the mean of log(its mass at each observed object's own place + context_floor):
    # an object it gets wrong costs log(floor), so one odd object cannot outweigh the rest
    context_floor: float = 0.1
    context_loss_weight: float = 0.05  # the context's negative log-likelihood against the squared error
    # the names' input vectors as [phrase | head word | the other words] (English noun phrases end in
    # their head: "red mug"): the context can then compare the noun and the modifiers apart
    word_parts: bool = False
    # training: the share of scene instances given a random observed subset (1 to n-1 of their
    # objects; the others are to place). The encoder then sees only the observed objects, as at
    # inference, and the loss scores the objects to place; the rest keep the paper's protocol.
    observed_share: float = 0.5
    # answers moved the least distance that keeps their footprints clear of the observed objects
    # and of each other (model.placement.kept_clear): a robot cannot put the toaster on the bowl.
    # Inference only; an answer with nothing observed is the decoder's own.
    keep_clear: bool = True

    @property
    def context_size(self) -> int:
        """Width of the decoder's context input c_i (0 without observed_input): the mixture's
        densest place, its mass there, the scene's fit, the node's own observed position and flag."""
        if not self.observed_input:
            return 0
        return 2 * self.position_size + 4

    @property
    def position_size(self) -> int:
        return 4 if self.predict_yaw else 2

    @classmethod
    def preset(
        cls, kind: SceneKind, *, node_masking: bool = False, scene_masking: bool = False, **overrides: Any
    ) -> NeatNetConfig:
        """The paper's settings for `kind`; node masking raises lr to 0.12 and the batch to 6;
        without masking u is fitted to the examples at inference (latent_fit_steps, fit_offset)."""
        values: dict[str, Any] = {"kind": kind}
        if kind == "abstract":
            # beta 0.01, not the paper's 0.08: with our normalised coordinates beta 0.08 makes the
            # KL term outweigh the squared error, and the posterior noise blurs the user clusters
            values.update(graph_dim=20, beta=0.01, lr=0.10)
        elif kind == "real":
            values.update(graph_dim=24, beta=0.01, lr=0.08)
        else:
            raise ValueError(f"unknown scene kind {kind!r} (abstract or real)")
        if node_masking:
            values.update(node_masking=0.1, lr=0.12, batch_users=6)
        if scene_masking:
            values.update(scene_masking=0.2)
        if not (node_masking or scene_masking):
            # whole scenes: u and the offset fitted to the example (docs/model.md, "Abstract scenes");
            # the masking presets keep the encoder's mean, which Tables 2-4 were measured with
            values.update(latent_fit_steps=20, fit_offset=True)
            if kind == "abstract":  # with the fit, a weaker KL term generalises better (ibid.)
                values.update(beta=0.001)
        values.update(overrides)
        return cls(**values)

    def noise_for_scene(self, scene_id: str) -> float:
        for key, std in self.position_noise.items():
            if key in scene_id:
                return std
        return self.default_position_noise

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> NeatNetConfig:
        known = {f.name for f in fields(cls)}
        values = {**LEGACY, **values} if values.get("observed_input") else values
        return cls(**{k: v for k, v in values.items() if k in known})

    def replace(self, **changes: Any) -> NeatNetConfig:
        return replace(self, **changes)


# context fields a checkpoint saved before they existed was trained with
LEGACY = {"context_floor": 1e-6}


@dataclass
class ObjectTable:
    """Raw semantic input of the O distinct objects a batch refers to (by row index)."""

    words: Tensor  # [O, word_dim]   word vector (zeros for abstract objects, never used)
    features: Tensor  # [O, feature_dim] semantic_features (zeros for real objects, never used)
    is_real: Tensor  # [O] bool

    def to(self, device: torch.device | str) -> ObjectTable:
        return ObjectTable(self.words.to(device), self.features.to(device), self.is_real.to(device))

    def rows(self, index: Tensor | tuple[slice, ...]) -> ObjectTable:
        """The rows `index` picks, as a table of that shape (e.g. per node: [S, N])."""
        return ObjectTable(self.words[index], self.features[index], self.is_real[index])


@dataclass
class SceneGraphs:
    """S scenes padded to N nodes. Real nodes: `present`; the encoder sees only `visible`
    (present and not masked). Scenes with no visible node are not averaged into u."""

    node_object: Tensor  # [S, N] long, row of ObjectTable (0 for padding)
    pos: Tensor  # [S, N, P] normalised positions (+ sin, cos yaw); zeros where absent
    present: Tensor  # [S, N] bool, node exists (decoded, scored)
    visible: Tensor  # [S, N] bool, node is in the encoder input; of a decoder graph: observed
    scene_user: Tensor  # [S] long, user index in the batch
    num_users: int

    def to(self, device: torch.device | str) -> SceneGraphs:
        return SceneGraphs(
            self.node_object.to(device),
            self.pos.to(device),
            self.present.to(device),
            self.visible.to(device),
            self.scene_user.to(device),
            self.num_users,
        )

    def observed_positions(self) -> Tensor:
        """[S * N, P] positions of the visible (of a decoder graph: observed) nodes, zero elsewhere."""
        return (self.pos * self.visible.unsqueeze(2)).flatten(0, 1)


def fully_connected(mask: Tensor) -> Tensor:
    """[S, N] node mask -> [S, N, N] adjacency: all pairs of masked-in nodes, plus self loops on
    every node (so padded rows of the attention softmax are never all -inf)."""
    eye = torch.eye(mask.shape[1], dtype=torch.bool, device=mask.device)
    return (mask.unsqueeze(2) & mask.unsqueeze(1)) | eye


def attention_bias(mask: Tensor) -> Tensor:
    """[S, N] node mask -> [S, N, N] additive attention bias: 0 on the edges of
    `fully_connected(mask)`, -inf elsewhere. Built once per batch, outside autograd."""
    return torch.zeros(mask.shape + mask.shape[-1:], device=mask.device).masked_fill_(~fully_connected(mask), float("-inf"))


def user_average(visible: Tensor, scene_user: Tensor, num_users: int) -> Tensor:
    """[U, S * N] weights that turn node features [S * N, G] into each user's mean over their
    scenes of the scene's add-pooled visible nodes (scenes with no visible node are left out):
    pooling and averaging are then one matrix product. No gradient flows through it."""
    seen = visible.any(dim=1).to(torch.float32)  # [S]
    owner = F.one_hot(scene_user, num_users).T.to(torch.float32) * seen  # [U, S]
    owner = owner / owner.sum(dim=1, keepdim=True).clamp(min=1.0)
    return (owner.unsqueeze(2) * visible.unsqueeze(0)).flatten(1)  # [U, S * N]


@dataclass
class PreparedGraphs:
    """Everything about a batch that does not depend on the weights (built without autograd).
    Node-wise tensors are flattened to M = S * N rows, so every node-wise layer is one plain
    matrix product; only attention uses the [S, N, N] layout."""

    shape: tuple[int, int]  # (S, N)
    semantic_input: Tensor  # [M, Din] each node's row of SemanticExtractor.inputs (the extractor runs per node)
    encoder_input: Tensor  # [M, P] positions, zero where not visible
    encoder_bias: Tensor  # [S, N, N] attention over visible nodes
    decoder_bias: Tensor  # [S, N, N] attention over present nodes
    average: Tensor  # [U, M] see user_average
    node_user: Tensor  # [M, U] one-hot: the user each node belongs to
    num_users: int
    observed: Tensor | None = None  # [S, N] bool: the decoder's observed nodes (None: none)
    observed_pos: Tensor | None = None  # [M, P] their positions, zero elsewhere


@dataclass
class Observation:
    """What the decoder sees of a batch's scenes: the observed nodes, their positions and every
    node's semantic input (the context heads compare names through it)."""

    observed: Tensor  # [S, N] bool
    pos: Tensor  # [M, P] the observed nodes' positions, zero elsewhere
    semantic_input: Tensor  # [M, Din] SemanticExtractor.inputs per node


@dataclass
class Context:
    """NeatNet.context: what the decoder takes from the observed objects of a batch's scenes."""

    features: Tensor  # [M, C] the decoder's context input (no gradient: the heads learn from context_nll)
    mode: Tensor  # [M, P] the densest place of the node's mixture over the observed objects
    gate_logit: Tensor  # [M, 1] log odds that `mode` is as likely at the true place as the decoder's answer
    has: Tensor  # [M, 1] bool: the node has observed objects to compare with
    attention: Tensor  # [S, N, N] the heads' weighed mixture: node i's weight on observed object j

    def answer(self, own: Tensor) -> Tensor:
        """`mode` where the gate finds it at least as likely at the true place as the decoder's own
        answer own [M, P], else own: a point answer, as a robot puts an object in one place (a mix
        of two places is neither)."""
        return torch.where((self.gate_logit > 0) & self.has, self.mode, own)


def prepare(graphs: SceneGraphs, semantic_input: Tensor) -> PreparedGraphs:
    """graphs, semantic_input [O, Din] (SemanticExtractor.inputs of the objects graphs.node_object
    refers to) -> the batch's weight-independent tensors."""
    with torch.no_grad():
        s, n = graphs.node_object.shape
        node_user = graphs.scene_user.repeat_interleave(n)  # [M]
        return PreparedGraphs(
            (s, n),
            semantic_input[graphs.node_object.flatten()],
            (graphs.pos * graphs.visible.unsqueeze(2)).flatten(0, 1),
            attention_bias(graphs.visible),
            attention_bias(graphs.present),
            user_average(graphs.visible, graphs.scene_user, graphs.num_users),
            F.one_hot(node_user, graphs.num_users).to(torch.float32),
            graphs.num_users,
        )


def dense_gat(layer: DenseGATConv, root: nn.Linear | None, x: Tensor, bias: Tensor) -> Tensor:
    """PyG's DenseGATConv (its parameters, its maths) on nodes x [S * N, F] of S fully connected
    scenes (attention restricted by the additive `bias` [S, N, N]) -> [S * N, H], in far fewer
    tensor operations than DenseGATConv.forward: a training step on graphs of ~10 nodes is
    dominated by per-operation overhead. With `root`: plus a residual term W_r x_i (as PyG
    GATConv(residual=True))."""
    s, n, _ = bias.shape
    if layer.heads != 1:  # the general path; the paper uses one head
        h = layer(x.view(s, n, x.shape[1]), torch.isfinite(bias), add_loop=False).flatten(0, 1)
        return h if root is None else h + root(x)
    w = x @ layer.lin.weight.T  # [M, H]
    a_src = (w @ layer.att_src.view(-1, 1)).view(s, n, 1)
    a_dst = (w @ layer.att_dst.view(-1, 1)).view(s, 1, n)
    # alpha_t[s, j, i]: attention of node i (destination) to node j (source), softmax over j - held
    # transposed because CPU softmax over a middle dimension of ~10 entries is ~3x faster than
    # over the last one (its backward ~5x); the same values
    alpha_t = torch.softmax(F.leaky_relu(a_src + a_dst, layer.negative_slope) + bias.transpose(1, 2), dim=1)
    width = w.shape[1]
    base = layer.bias if root is None else torch.addmm(layer.bias, x, root.weight.T).view(s, n, width)  # bias (+ W_r x)
    return torch.baddbmm(base, alpha_t.transpose(1, 2), w.view(s, n, width)).view(s * n, width)  # [M, H] = base + alpha @ w


class SemanticExtractor(nn.Module):
    """Object identity -> semantic embedding s: FC layers over the word vector (real objects) or
    the feature vector (abstract objects); trained end to end."""

    def __init__(self, config: NeatNetConfig):
        super().__init__()
        self.word_in = nn.Linear(config.word_dim, config.semantic_hidden)
        self.feature_in = nn.Linear(config.feature_dim, config.semantic_hidden)
        self.out = nn.Linear(config.semantic_hidden, config.semantic_dim)
        # fixed standardisation of the features (from the config, so not in the state_dict)
        shift = config.feature_shift or [0.0] * config.feature_dim
        scale = config.feature_scale or [1.0] * config.feature_dim
        self.register_buffer("feature_shift", torch.tensor(shift, dtype=torch.float32), persistent=False)
        self.register_buffer("feature_scale", torch.tensor(scale, dtype=torch.float32), persistent=False)

    def inputs(self, objects: ObjectTable) -> Tensor:
        """The weight-independent part, [O, word_dim + feature_dim + 2]: word vector (zero for an
        abstract object) | standardised features (zero for a real one) | 1 if real | 1 if abstract.
        Training builds it once per dataset; `from_inputs` then needs one product for both input
        layers (the same sums as choosing word_in or feature_in per object, biases included)."""
        real = objects.is_real.unsqueeze(1).to(objects.words.dtype)  # [O, 1]
        features = (objects.features - self.feature_shift) / self.feature_scale
        return torch.cat([objects.words * real, features * (1 - real), real, 1 - real], dim=1)

    def from_inputs(self, inputs: Tensor) -> Tensor:
        """inputs [M, Din] (see `inputs`) -> s [M, Ds]."""
        parts = [self.word_in.weight, self.feature_in.weight, self.word_in.bias.unsqueeze(1), self.feature_in.bias.unsqueeze(1)]
        weight = torch.cat(parts, dim=1)  # [H, Din]
        return self.out(F.leaky_relu(inputs @ weight.T, 0.2))  # [M, Ds]

    def forward(self, objects: ObjectTable) -> Tensor:
        """[O] objects -> s [O, Ds]."""
        return self.from_inputs(self.inputs(objects))


class NeatNet(nn.Module):
    def __init__(self, config: NeatNetConfig):
        # imported where the layers are built: `import torch_geometric` takes seconds (it imports
        # torch._dynamo, and transformers and pandas where installed), which every import of this
        # module (test collection, the CLI, the server) would otherwise pay
        from torch_geometric.nn import DenseGATConv  # noqa: PLC0415 torch_geometric imports transformers where it is installed (about 2 s)

        super().__init__()
        self.config = config
        c = config
        self.semantic = SemanticExtractor(c)
        # encoder E_phi
        self.enc_gat = DenseGATConv(c.semantic_dim + c.position_size, c.encoder_gat_dim, heads=c.gat_heads, concat=False)
        self.enc_root = nn.Linear(c.semantic_dim + c.position_size, c.encoder_gat_dim, bias=False) if c.gat_residual else None
        self.enc_node = nn.Linear(c.encoder_gat_dim, c.graph_dim)
        self.extractor = nn.Sequential(
            nn.Linear(c.graph_dim, c.extractor_hidden), nn.LeakyReLU(0.2), nn.Linear(c.extractor_hidden, 2 * c.latent_dim)
        )
        # position predictor D_theta
        dec_in = c.semantic_dim + c.latent_dim + c.context_size
        self.dec_gat = DenseGATConv(dec_in, c.decoder_gat_dim, heads=c.gat_heads, concat=False)
        self.dec_root = nn.Linear(dec_in, c.decoder_gat_dim, bias=False) if c.gat_residual else None
        self.dec_node = nn.Sequential(
            nn.Linear(c.decoder_gat_dim, c.decoder_hidden), nn.LeakyReLU(0.2), nn.Linear(c.decoder_hidden, c.position_size)
        )
        if c.observed_input:  # the context c_i (after the paper's layers, so their order in the flat parameter holds)
            names = c.word_dim + c.feature_dim + 2  # SemanticExtractor.inputs: a linear metric on the names' vectors
            self.ctx_key = nn.Linear(names, c.context_heads * c.context_dim)
            self.ctx_sharpness = nn.Parameter(torch.full((c.context_heads,), math.log(10.0)))  # log of each cosine's scale
            self.ctx_trust = nn.Parameter(torch.tensor(math.log(3.0)))  # log of the scale of the heads' fits
            self.ctx_gate = nn.Linear(3, 1)  # (log mass at the densest place, the scene's fit, observed) -> logit

    # --- the VAE, in small pieces ------------------------------------------------------------

    def node_semantics(self, objects: ObjectTable, node_object: Tensor) -> Tensor:
        """[S, N] object rows -> [S, N, Ds]; the extractor runs once per distinct object."""
        return F.embedding(node_object, self.semantic(objects))

    def encode_prepared(self, s: Tensor, batch: PreparedGraphs) -> tuple[Tensor, Tensor]:
        """s [M, Ds] -> mu, logvar [U, L]: GAT over each scene's visible nodes, node-wise linear
        layer, add-pool per scene, mean over each user's scenes, preference extractor."""
        x = torch.cat([s, batch.encoder_input], dim=1)  # [M, Ds+P]; hidden positions are zero
        h = self.enc_node(F.elu(dense_gat(self.enc_gat, self.enc_root, x, batch.encoder_bias)))  # [M, G]
        graph = batch.average @ h  # [U, G]; invisible nodes have weight 0
        mu, logvar = self.extractor(graph).chunk(2, dim=1)  # [U, L] each
        return mu, logvar

    def encode(self, s: Tensor, pos: Tensor, visible: Tensor, scene_user: Tensor, num_users: int) -> tuple[Tensor, Tensor]:
        """s [S, N, Ds], pos [S, N, P], visible [S, N] -> mu, logvar [U, L]."""
        with torch.no_grad():
            batch = PreparedGraphs(
                tuple(visible.shape),
                None,
                (pos * visible.unsqueeze(2)).flatten(0, 1),
                attention_bias(visible),
                torch.empty(0),
                user_average(visible, scene_user, num_users),
                torch.empty(0),
                num_users,
            )
        return self.encode_prepared(s.flatten(0, 1), batch)

    def reparametrize(self, mu: Tensor, logvar: Tensor) -> Tensor:
        """Sample u ~ N(mu, exp(logvar)) while training; the mean at inference."""
        if self.training:
            return mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        return mu

    def context(self, seen: Observation) -> Context:
        """What each node sees of its scene's observed objects (`Context`).

        Head h's attention from node i to the observed objects j != i is a softmax of a scaled
        cosine of learnt projections of the names' inputs. A head's fit is the leave-one-out
        log-likelihood of the observed objects' own positions under its mixture (a Gaussian of
        context_sigma at each other observed object): high when this person put the things the
        head finds similar together. The heads' mixtures are weighed by a softmax of their fits.
        The answer's candidate is the mixture's densest place: one mean-shift step from the
        observed object of highest density."""
        c = self.config
        observed, pos = seen.observed, seen.pos
        m, p = pos.shape
        sn, n = observed.shape
        h, d = c.context_heads, c.context_dim
        key = F.normalize(self.ctx_key(seen.semantic_input).view(sn, n, h, d), dim=3).transpose(1, 2)  # [S, H, N, D]
        logits = (key @ key.transpose(2, 3)) * self.ctx_sharpness.exp().view(1, h, 1, 1)  # [S, H, i, j]
        sources = observed.unsqueeze(1) & ~torch.eye(n, dtype=torch.bool, device=pos.device)  # [S, i, j]: observed, not itself
        has = sources.any(dim=2)  # [S, N]: the node has an observed object to compare with
        attention = torch.softmax(logits.masked_fill(~sources.unsqueeze(1), -1e4), dim=3) * has.view(sn, 1, n, 1)  # [S, H, i, j]
        xy = pos.view(sn, n, p)[..., :2]
        kernel = torch.exp(-(xy.unsqueeze(2) - xy.unsqueeze(1)).pow(2).sum(dim=3) / (2 * c.context_sigma**2))  # [S, N, N]
        judged = observed & has  # [S, N]: observed objects with another observed one
        left_out = torch.log((attention * kernel.unsqueeze(1)).sum(dim=3) + c.context_floor)  # [S, H, N]: at its own position
        fit = (left_out * judged.unsqueeze(1)).sum(dim=2) / judged.sum(dim=1, keepdim=True).clamp(min=1)  # [S, H]
        weight = torch.softmax(fit * self.ctx_trust.exp(), dim=1)  # [S, H]
        mixed = (weight.view(sn, h, 1, 1) * attention).sum(dim=1)  # [S, i, j]
        density = (mixed @ kernel).masked_fill(~observed.unsqueeze(1), -1.0)  # [S, i, j]: node i's mixture at observed j
        near = kernel.gather(1, density.argmax(dim=2, keepdim=True).expand(sn, n, n)) * mixed  # [S, i, k]
        mass = near.sum(dim=2)  # [S, N]: the mixture's mass at its densest place
        mode = (near @ pos.view(sn, n, p)) / mass.clamp(min=1e-9).unsqueeze(2)  # [S, N, P]
        scene_fit = (weight * fit).sum(dim=1, keepdim=True).expand(sn, n)  # [S, N]
        stats = torch.stack([torch.log(mass + 1e-6), scene_fit, has.to(pos.dtype)], dim=2).reshape(m, 3) * has.reshape(m, 1)
        flag = observed.reshape(m, 1).to(pos.dtype)
        features = torch.cat([mode.reshape(m, p).detach(), stats.detach(), pos, flag], dim=1)  # [M, C]
        return Context(features, mode.reshape(m, p).detach(), self.ctx_gate(stats.detach()), has.reshape(m, 1), mixed)

    def context_nll(self, context: Context, seen: Observation, target: Tensor) -> Tensor:
        """[M] -log of each node's true position (target [M, P]) under its mixture over the observed
        objects (what trains the heads and their weighing); meaningless where context.has is false."""
        sn, n = seen.observed.shape
        xy = seen.pos.view(sn, n, -1)[..., :2]
        true = target.view(sn, n, -1)[..., :2]
        kernel = torch.exp(-(true.unsqueeze(2) - xy.unsqueeze(1)).pow(2).sum(dim=3) / (2 * self.config.context_sigma**2))
        likelihood = (context.attention * kernel).sum(dim=2)  # [S, N]
        return -torch.log(likelihood + 1e-6).flatten()

    def decode_own(self, s: Tensor, bias: Tensor, u_node: Tensor, context: Context | None = None) -> Tensor:
        """s [M, Ds], u_node [M, L] (+ the context) -> the decoder's own positions [M, P]."""
        parts = [s, u_node]
        if self.config.observed_input:  # nothing observed: an empty context
            parts.append(context.features if context is not None else s.new_zeros(s.shape[0], self.config.context_size))
        return self.dec_node(F.elu(dense_gat(self.dec_gat, self.dec_root, torch.cat(parts, dim=1), bias)))  # [M, P]

    def decode_prepared(self, s: Tensor, bias: Tensor, u_node: Tensor, seen: Observation | None = None) -> Tensor:
        """s [M, Ds], u_node [M, L] (+ what is observed) -> predicted positions [M, P]. With
        observed_input the answer is the context's densest place where its gate trusts it, else
        the decoder's own (`Context.answer`)."""
        context = self.context(seen) if seen is not None and self.config.observed_input else None
        own = self.decode_own(s, bias, u_node, context)
        return own if context is None else context.answer(own)

    def decode(self, s: Tensor, present: Tensor, u_scene: Tensor, seen: Observation | None = None) -> Tensor:
        """s [S, N, Ds], present [S, N], u_scene [S, L] (+ what is observed) -> predicted
        positions [S, N, P]."""
        with torch.no_grad():
            bias = attention_bias(present)
        n = s.shape[1]
        u_node = u_scene.repeat_interleave(n, dim=0)
        return self.decode_prepared(s.flatten(0, 1), bias, u_node, seen).view(s.shape[0], n, self.config.position_size)

    @staticmethod
    def kl_loss(mu: Tensor, logvar: Tensor) -> Tensor:
        """KL(N(mu, sigma^2) || N(0, I)) per user [U]."""
        return -0.5 * torch.sum(1 + logvar - mu.pow(2) - logvar.exp(), dim=1)

    def loss_weights(self, present: Tensor, scene_batch: Tensor, batch_users: Tensor) -> tuple[Tensor, Tensor]:
        """present [S, N] nodes of the scenes of B batches (scene_batch [S]: each scene's batch;
        batch_users [B]: users per batch) -> (error weights [S, N, P], KL weights [B]): a batch's
        loss = sum(weights * squared error) + kl_weight * sum over its users of KL. Error weights
        are 1 for x and y, yaw_weight for sin and cos, 0 on padding, divided by the scene's
        batch's number of (x, y) coordinates (see NeatNetConfig.kl_reduction). No gradient."""
        c = self.config
        per_coordinate = torch.tensor([1.0, 1.0] + [c.yaw_weight] * (c.position_size - 2), device=present.device)
        nodes = torch.zeros(batch_users.shape[0], device=present.device)
        nodes.index_add_(0, scene_batch, present.sum(dim=1).to(torch.float32))  # [B] decoded objects per batch
        coordinates = 2 * nodes.clamp(min=1)  # [B]
        weights = present.unsqueeze(2) * per_coordinate / coordinates[scene_batch].view(-1, 1, 1)
        if c.kl_reduction == "per_coordinate":
            kl_weight = c.beta / coordinates
        elif c.kl_reduction == "per_user":
            kl_weight = c.beta / batch_users.to(device=present.device, dtype=torch.float32).clamp(min=1)
        else:
            raise ValueError(f"kl_reduction {c.kl_reduction!r}: 'per_coordinate' or 'per_user'")
        return weights, kl_weight

    def loss_terms(
        self,
        batch: PreparedGraphs,
        target: Tensor,
        weights: Tensor,
        kl_weight: Tensor,
        *,
        zero_u: bool = False,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """One forward pass over a prepared batch: (loss, recon, mean KL per user, pred [M, P]),
        target [M, P]; weights [M, P] and kl_weight from loss_weights. The semantic extractor
        runs on the batch's nodes only: its cost follows the batch, not the object catalogue."""
        s = self.semantic.from_inputs(batch.semantic_input)  # [M, Ds]
        mu, logvar = self.encode_prepared(s, batch)  # [U, L]
        u = torch.zeros_like(mu) if zero_u else self.reparametrize(mu, logvar)
        seen = None if batch.observed is None else Observation(batch.observed, batch.observed_pos, batch.semantic_input)
        context = self.context(seen) if seen is not None and self.config.observed_input else None
        own = self.decode_own(s, batch.decoder_bias, batch.node_user @ u, context)  # [M, P]
        recon = ((own - target).pow(2) * weights).sum()
        kl = 0.5 * (mu.pow(2) + logvar.exp() - logvar - 1).sum()  # summed over users: kl_loss(mu, logvar).sum()
        loss = recon + kl_weight * kl
        pred = own
        if context is not None and seen is not None:  # per scored node, weighed as the squared error's x coordinate is
            pred = context.answer(own)
            scored = weights[:, 0] * context.has[:, 0]
            # the heads learn the likelihood of the true places; the gate whether to answer with the
            # densest place: unless only the decoder's answer is at the true place (within two sigma)
            near = (2 * self.config.context_sigma) ** 2
            mode_right = (context.mode - target)[:, :2].pow(2).sum(dim=1) < near
            own_right = (own.detach() - target)[:, :2].pow(2).sum(dim=1) < near
            gate = F.binary_cross_entropy_with_logits(
                context.gate_logit[:, 0], (mode_right | ~own_right).to(own.dtype), reduction="none"
            )
            loss = loss + ((self.config.context_loss_weight * self.context_nll(context, seen, target) + gate) * scored).sum()
        return loss, recon, kl.detach() / max(mu.shape[0], 1), pred

    def forward(
        self, objects: ObjectTable, graphs: SceneGraphs, target: Tensor | None = None, *, zero_u: bool = False
    ) -> tuple[Tensor, Tensor | None]:
        """Encode each user's visible scene content, decode all their scenes.
        Returns (pred [S, N, P], loss) - loss is None without `target` [S, N, P] (clean positions;
        `graphs.pos` may carry noise); see loss_weights."""
        batch = prepare(graphs, self.semantic.inputs(objects))
        s, n = batch.shape
        one_batch = torch.zeros(s, dtype=torch.long, device=graphs.present.device)
        weights, kl_weight = self.loss_weights(graphs.present, one_batch, torch.tensor([graphs.num_users]))
        flat_target = target.flatten(0, 1) if target is not None else torch.zeros_like(weights).flatten(0, 1)
        loss, _, _, pred = self.loss_terms(batch, flat_target, weights.flatten(0, 1), kl_weight[0], zero_u=zero_u)
        if target is None:
            return pred.view(s, n, pred.shape[1]), None
        return pred.view(s, n, pred.shape[1]), loss

    def user_vectors(self, objects: ObjectTable, graphs: SceneGraphs) -> tuple[Tensor, Tensor]:
        """mu, logvar [U, L] of each user's posterior (no decoding)."""
        s = self.node_semantics(objects, graphs.node_object)
        return self.encode(s, graphs.pos, graphs.visible, graphs.scene_user, graphs.num_users)

    def example_offsets(self, pred: Tensor, graphs: SceneGraphs) -> Tensor:
        """pred [..., S, N, P] decoded example scenes -> [..., S, 1, P]: the (x, y) shift that moves
        each decoded scene's visible nodes onto the example's best (their mean residual; sin and
        cos are not shifted). Zero without NeatNetConfig.fit_offset."""
        if not self.config.fit_offset:
            return torch.zeros_like(pred[..., :1, :])
        visible = graphs.visible.unsqueeze(2).to(pred.dtype)  # [S, N, 1]
        residual = ((graphs.pos - pred) * visible).sum(dim=-2, keepdim=True) / visible.sum(dim=-2, keepdim=True).clamp(min=1)
        return torch.cat([residual[..., :2], torch.zeros_like(residual[..., 2:])], dim=-1)

    def example_residuals(self, pred: Tensor, graphs: SceneGraphs) -> Tensor:
        """pred [S, N, P] decoded example scenes -> [S] squared (x, y) distance of each example from
        its decode shifted by example_offsets (over its visible nodes)."""
        shifted = pred + self.example_offsets(pred, graphs)
        return ((graphs.pos[..., :2] - shifted[..., :2]).pow(2) * graphs.visible.unsqueeze(2)).sum(dim=(1, 2))

    def residual_freedom(self, visible: Tensor) -> Tensor:
        """visible [S, N] -> [S] float: an example residual's degrees of freedom (two per visible
        node, less the two the offset takes)."""
        return (2 * visible.sum(dim=1) - (2 if self.config.fit_offset else 0)).clamp(min=0).to(torch.float32)

    def decode_examples(self, s: Tensor, graphs: SceneGraphs, u: Tensor) -> Tensor:
        """s [S, N, Ds] of `graphs`' nodes, u [K, U, L] (K candidates per user) -> [K, S, N, P]:
        each user's example scenes decoded with each candidate."""
        k, (n_scenes, n) = u.shape[0], graphs.visible.shape
        bias = attention_bias(graphs.visible).repeat(k, 1, 1)  # [K * S, N, N]
        u_node = u[:, graphs.scene_user].repeat_interleave(n, dim=1).flatten(0, 1)  # [K * S * N, L]
        return self.decode_prepared(s.flatten(0, 1).repeat(k, 1), bias, u_node).view(k, n_scenes, n, -1)

    def example_error(self, s: Tensor, graphs: SceneGraphs, u: Tensor) -> Tensor:
        """How badly candidate user vectors explain each user's visible example nodes: s [S, N, Ds]
        of `graphs`' nodes, u [K, U, L] (K candidates per user) -> [K, U], the loss's weighted
        squared error of the decoded examples (shifted by example_offsets) plus beta * |u|^2 / 2
        (-log N(u; 0, I) + const)."""
        return self.decoded_error(self.decode_examples(s, graphs, u), graphs, u)

    def decoded_error(self, pred: Tensor, graphs: SceneGraphs, u: Tensor) -> Tensor:
        """example_error of already decoded examples pred [K, S, N, P] (decode_examples of u [K, U, L])."""
        c = self.config
        k = u.shape[0]
        pred = pred + self.example_offsets(pred, graphs)
        per_coordinate = torch.tensor([1.0, 1.0] + [c.yaw_weight] * (c.position_size - 2), device=pred.device)
        weights = graphs.visible.unsqueeze(2) * per_coordinate  # [S, N, P]
        scene_error = ((pred - graphs.pos).pow(2) * weights).sum(dim=(2, 3))  # [K, S]
        error = torch.zeros(k, graphs.num_users, device=pred.device).index_add_(1, graphs.scene_user, scene_error)
        return error + 0.5 * c.beta * u.pow(2).sum(dim=2)

    def fit_user_vectors(
        self,
        objects: ObjectTable,
        graphs: SceneGraphs,
        mu: Tensor,
        steps: int,
        grid_pred: Tensor | None = None,
    ) -> Tensor:
        """u [U, L] that minimises example_error: the best of the posterior mean and a grid over
        the prior (2-d or less, latent_grid), then `steps` Adam steps, all users at once (each user's
        error depends on their own u only, so one summed objective fits them independently).
        grid_pred [G, S, N, P]: the examples already decoded with each grid point (a decoded example
        depends on its objects and u only, not on the positions: model/checkpoint.py caches them)."""
        with torch.no_grad():
            s = self.node_semantics(objects, graphs.node_object)
            candidates, error = mu.unsqueeze(0), self.example_error(s, graphs, mu.unsqueeze(0))  # [1, U, L], [1, U]
            grid = latent_grid(mu.shape[1], mu.device)
            if grid is not None:
                points = grid.unsqueeze(1).expand(-1, mu.shape[0], -1)  # [G, U, L]
                if grid_pred is None:
                    per_chunk = max(1, FIT_ROWS // max(1, graphs.visible.numel()))  # bounded memory for many users
                    grid_error = torch.cat([self.example_error(s, graphs, chunk) for chunk in points.split(per_chunk)])
                else:
                    grid_error = self.decoded_error(grid_pred, graphs, points)
                candidates, error = torch.cat([candidates, points]), torch.cat([error, grid_error])  # [K, U, L], [K, U]
            best = candidates.gather(0, error.argmin(dim=0).view(1, -1, 1).expand(1, -1, mu.shape[1]))[0]
            # what example_error rebuilds on every call, once for all the steps
            s_flat, bias, n = s.flatten(0, 1), attention_bias(graphs.visible), graphs.visible.shape[1]

        def gradient(u: Tensor) -> Tensor:  # of the summed example_error
            u_node = u[graphs.scene_user].repeat_interleave(n, dim=0)  # [S * N, L]
            pred = self.decode_prepared(s_flat, bias, u_node).view(1, *graphs.visible.shape, -1)
            return torch.autograd.grad(self.decoded_error(pred, graphs, u.unsqueeze(0)).sum(), u)[0]

        return adam(best.clone().requires_grad_(True), gradient, steps, LATENT_LR).detach()


def adam(
    x: Tensor,
    gradient: Callable[[Tensor], Tensor],
    steps: int,
    lr: float,
    betas: tuple[float, float] = (0.9, 0.999),
    eps: float = 1e-8,
) -> Tensor:
    """`steps` updates of x (in place, returned) by torch.optim.Adam's single-tensor rule
    (no weight decay, not amsgrad): the same floats without the optimiser's per-step overhead,
    which dominated a step of the latent fit."""
    beta1, beta2 = betas
    exp_avg, exp_avg_sq = torch.zeros_like(x), torch.zeros_like(x)
    for step in range(1, steps + 1):
        grad = gradient(x)
        with torch.no_grad():
            exp_avg.lerp_(grad, 1 - beta1)
            exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            denom = (exp_avg_sq.sqrt() / (1 - beta2**step) ** 0.5).add_(eps)
            x.addcdiv_(exp_avg, denom, value=-lr / (1 - beta1**step))
    return x


def shrinkage_gain(squared: Tensor, freedom: Tensor, noise: Tensor) -> Tensor:
    """How far to move a decoded scene towards the user's example, per example [S] in [0, 1]:
    positive-part James-Stein, 1 - (d - 2) sigma^2 / |r|^2 for a residual r of d degrees of
    freedom (example_residuals) and noise variance sigma^2 per degree (NaN: unknown, no move).
    A residual of pure noise (|r|^2 ~ d sigma^2) gives ~2 / d; a decode far off gives ~1."""
    gain = 1 - (freedom - 2).clamp(min=0) * noise / squared
    return torch.nan_to_num(gain, nan=0.0, posinf=0.0, neginf=0.0).clamp(0.0, 1.0)


def latent_grid(latent_dim: int, device: torch.device | str) -> Tensor | None:
    """[G, L] the points of fit_user_vectors' search over the prior (LATENT_GRID per axis on
    [-3, 3]); None above 2 dimensions (too many points)."""
    if latent_dim > 2:
        return None
    axis = torch.linspace(-3.0, 3.0, LATENT_GRID, device=device)
    return torch.cartesian_prod(*[axis] * latent_dim).view(-1, latent_dim)


def yaw_from_output(pred: Tensor) -> Tensor:
    """[..., 4] prediction -> yaw [...] radians (atan2 of the predicted sin, cos)."""
    return torch.atan2(pred[..., 2], pred[..., 3])
