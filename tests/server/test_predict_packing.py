"""How NeatNet packs a batch of /predict requests (model/checkpoint.py SceneLayout, BatchTable):
the answers are those of the training code's packer (model.data ObjectIndex, known_instance,
pack_scenes) decoded one request at a time, and a request's answer does not depend on the
requests batched with it, also when their inline scenes share an id but not their objects."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.data import ObjectIndex, SceneInstance, known_instance, object_key, pack_scenes
from model.methods.base import Pose, UserExamples, target_from_names
from model.neatnet import Observation, yaw_from_output
from model.placement import kept_clear
from server.model_commands import fit_method
from sim_scenes.catalog import get_scene
from sim_scenes.simulated import simulate_dataset

SCENES = ["dining", "office"]


@pytest.fixture(scope="module")
def neatnet(tmp_path_factory):
    """A NeatNet with the observed-object context, fitted briefly on a small simulated study."""

    dataset, _ = simulate_dataset("sim", SCENES, 8, seed=0)
    method, _ = fit_method(
        dataset,
        "NeatNet",
        SCENES,
        n_test=2,
        seed=0,
        epochs=5,
        work_dir=tmp_path_factory.mktemp("fit"),
        overrides={"lr": 0.02, "observed_input": True},
    )
    return method


def reference(trained, examples: list, target) -> dict[str, Pose]:
    """One observed request decoded alone, its tensors built by the training code's packer."""
    c = trained.config
    objs = target.objects()
    objects = [(ex.scene, o) for ex in examples for o in ex.scene.objects] + [(target.scene, o) for o in objs]
    index = ObjectIndex.build(objects, trained.words, c.word_dim, c.feature_dim)
    encoder = pack_scenes(
        [known_instance(0, ex.scene, ex.placements, index, trained.normaliser, c.position_size) for ex in examples],
        1,
        c.position_size,
    )
    seen = target.observed
    known = np.array([o.id in seen for o in objs])
    poses = np.array([(seen[o.id].x, seen[o.id].y, seen[o.id].yaw) if o.id in seen else (0.0, 0.0, 0.0) for o in objs])
    pos = trained.normaliser.normalise(target.scene, poses[:, :2])
    if c.position_size == 4:
        pos = np.concatenate([pos, np.sin(poses[:, 2:]), np.cos(poses[:, 2:])], axis=1)
    pos[~known] = 0.0
    rows = [index.rows[object_key(target.scene, o)] for o in objs]
    decoder = pack_scenes([SceneInstance(0, rows, pos.astype(np.float32), known)], 1, c.position_size)
    table, model = index.table(), trained.model.eval()
    with torch.no_grad():
        mu, _ = model.user_vectors(table, encoder)
        s = model.node_semantics(table, decoder.node_object)
        observation = Observation(
            decoder.visible, decoder.observed_positions(), model.semantic.inputs(table)[decoder.node_object.flatten()]
        )
        pred = model.decode(s, decoder.present, mu[decoder.scene_user], observation)
    yaw = yaw_from_output(pred)[0].numpy() if c.predict_yaw else np.zeros(len(objs))
    xy = trained.normaliser.denormalise(target.scene, pred[0, : len(objs), :2].numpy())
    return {o.id: Pose(float(xy[i, 0]), float(xy[i, 1]), float(yaw[i])) for i, o in enumerate(objs)}


def inline(names: list[str], seen: dict[int, tuple[float, float]], surface=None, scene_id: str = "request-target"):
    """A robot's request: an inline table of `names`, the objects at the indices of `seen` observed there."""
    target = target_from_names(names, surface=surface, scene_id=scene_id)
    ids = target.scene.object_ids
    observed = {ids[i]: Pose(x, y, 0.3 * i) for i, (x, y) in seen.items()}
    asked = [o for o in ids if o not in observed]
    return UserExamples("robot", {target.scene.id: observed}), type(target)(target.scene, asked)


def requests() -> list:
    office, dining = get_scene("office"), get_scene("dining")
    out = [
        inline(["mug", "laptop", "stapler", "notebook", "pen"], {0: (0.2, 0.1), 3: (-0.3, -0.2)}),
        inline(["t-shirt", "sock", "towel"], {1: (0.1, 0.1)}, scene_id="request-target"),
        inline(["t shirt", "sock", "towel", "pillow"], {1: (-0.1, 0.0), 3: (0.2, -0.1)}, scene_id="request-target"),
    ]
    ids = office.object_ids  # a stored scene, half of it observed
    out.append(
        (
            UserExamples("u", {"office": {o: Pose(0.05 * i - 0.2, 0.02 * i - 0.1, 0.1) for i, o in enumerate(ids[:5])}}),
            type(out[0][1])(office, ids[5:]),
        )
    )
    ids = dining.object_ids
    out.append(
        (
            UserExamples("v", {"dining": {o: Pose(0.1 - 0.04 * i, 0.05, 0.0) for i, o in enumerate(ids[::2])}}),
            type(out[0][1])(dining, [o for o in ids if o not in ids[::2]]),
        )
    )
    return out


def test_batched_answers_are_the_reference_packers_one_request_at_a_time(neatnet) -> None:
    batch = requests()
    answers = neatnet.predict_many(batch)
    for (examples, target), answer in zip(batch, answers):
        encoded, [decoded] = neatnet._request(examples, target)
        assert decoded.observed, "every request here observes part of its table"
        decoded_alone = reference(neatnet.trained, encoded, decoded)
        # what the method answers: the decoder's places kept clear of the observed objects
        expected = kept_clear(target.scene, {o: decoded_alone[o] for o in target.object_ids}, decoded.observed)
        assert list(answer) == list(target.object_ids)
        for o, pose in answer.items():
            np.testing.assert_allclose([pose.x, pose.y, pose.yaw], [expected[o].x, expected[o].y, expected[o].yaw], atol=1e-6)


def test_an_answer_does_not_depend_on_the_requests_batched_with_it(neatnet) -> None:
    """The two inline tables share their scene id and an object id ("t_shirt") but not its name,
    so not its word vector; and a request whose target needs the latent fit rides along."""
    batch = requests()
    dining = get_scene("dining")
    batch.append(
        (
            UserExamples("w", {"office": {o: Pose(0.01 * i, -0.02 * i) for i, o in enumerate(get_scene("office").object_ids)}}),
            type(batch[0][1])(dining, dining.object_ids),
        )
    )
    together = neatnet.predict_many(batch)
    for request, answer in zip(batch, together):
        alone = neatnet.predict_many([request])[0]
        for o, pose in answer.items():
            np.testing.assert_allclose([pose.x, pose.y, pose.yaw], [alone[o].x, alone[o].y, alone[o].yaw], atol=1e-6)
    assert together[1]["t_shirt"] != together[2]["t_shirt"]


def test_a_scene_is_laid_out_once_per_model(neatnet) -> None:
    trained = neatnet.trained
    office = get_scene("office")
    first = trained.layout(office)
    assert trained.layout(office) is first
    assert first.keys == [f"word:{o.name}" for o in office.objects]
    np.testing.assert_array_equal(first.words[0], trained.words([(office.objects[0].name, "office/x")])[office.objects[0].name])


def test_a_target_with_nothing_observed_gets_the_decoders_own_places(neatnet) -> None:
    """A whole office predicted from the user's dining example, batched with observed requests:
    its answers are the decoder's, not moved apart or onto the surface (the paper's protocol)."""
    dining = get_scene("dining")
    office = get_scene("office")
    whole = (
        UserExamples("w", {"dining": {o: Pose(0.03 * i - 0.1, 0.0) for i, o in enumerate(dining.object_ids)}}),
        type(requests()[0][1])(office, office.object_ids),
    )
    answer = neatnet.predict_many([*requests(), whole])[-1]
    encoded, [decoded] = neatnet._request(*whole)
    assert not decoded.observed
    raw = neatnet.trained.predict_batch([(encoded, [decoded])])[0][0]
    for o, pose in answer.items():  # (batched or alone: the same decode up to float rounding)
        np.testing.assert_allclose([pose.x, pose.y, pose.yaw], [raw[o].x, raw[o].y, raw[o].yaw], atol=1e-6)
