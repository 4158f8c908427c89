"""The held-out summary and the user space need the participant split a trained model records
(model/checkpoint.py TrainedNeatNet.recorded_split): a model without one is told apart clearly."""

from __future__ import annotations

import pytest

from model.checkpoint import TrainedNeatNet, WordVectorStore
from model.data import Normaliser, Split
from model.evaluation import heldout_summary
from model.user_space import user_space
from tests.model.test_neatnet import eval_model


def test_a_recorded_split_is_read_from_the_models_meta() -> None:
    split = Split(["a", "b"], ["c"], seed=3)
    net = TrainedNeatNet(eval_model(), Normaliser(), WordVectorStore("unused"), {"split": split.to_dict()})
    assert net.recorded_split() == split


def test_a_model_without_a_split_has_no_heldout_summary_nor_user_space(toy_dataset) -> None:
    net = TrainedNeatNet(eval_model(), Normaliser(), WordVectorStore("unused"), {"scenes": ["dining"]})
    with pytest.raises(ValueError, match="no participant split"):
        heldout_summary(net, toy_dataset)
    with pytest.raises(ValueError, match="no participant split"):
        user_space(net, toy_dataset)
