"""The abstract-scene underfit (docs/model.md, "Abstract scenes") must not come back: a short
training with the abstract preset on a tiny simulated population must reconstruct the held-out test
users' scenes at least as well as Positive-Example (the user's own example), both scored against the
simulated ideal.

The population differs only in grouping (colour or shape; lines along x, ascending, no flip), with
the personal gap, offset and noise of the default population - the paper's participants' main
difference. Measured with 24 users (16 train / 8 test), 200 epochs, seed 1, Positive-Example 3.23
cm: the preset before the fix (raw features, beta 0.08, u the encoder's mean) 9.86 cm (3.1x);
standardised features, u the encoder's mean: beta 0.01 5.41 cm (1.7x), beta 0.001 4.31 cm (1.3x);
u and the offset fitted to the example: beta 0.01 2.53 cm (0.78x), beta 0.001 (the preset now)
1.77 cm (0.55x).
"""

from __future__ import annotations

from model.experiments.ablation import ideal_errors_cm
from model.experiments.data import GroundTruth
from model.neatnet import NeatNetConfig
from model.train import TrainConfig, train
from sim_scenes.simulated import ProfileConfig, simulate_dataset

FACTOR = 1.0  # NeatNet's error vs ideal at most this times Positive-Example's (the target of docs/model.md)
GROUPING_ONLY = ProfileConfig(p_lines_along_x=1.0, p_ascending=1.0, p_group_flip=0.0)


def test_short_abstract_training_is_at_least_as_good_as_positive_example_on_test_users():
    dataset, truth = simulate_dataset("abstract-fit", ["abstract_1"], 24, seed=1, config=GROUPING_ONLY)
    result = train(dataset, TrainConfig(NeatNetConfig.preset("abstract", epochs=200), seed=0))
    neatnet_cm, positive_cm = ideal_errors_cm(
        result.model, dataset, GroundTruth(truth.study_truth(), dataset), "abstract_1", result.split.test
    )
    assert positive_cm > 2.0  # the placement noise NeatNet has to see through
    assert neatnet_cm <= FACTOR * positive_cm, f"NeatNet {neatnet_cm:.2f} cm vs Positive-Example {positive_cm:.2f} cm"
