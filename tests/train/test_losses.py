"""Losses shared by the training procedures."""

import pytest

torch = pytest.importorskip("torch")

from fearl.errors import ConfigError  # noqa: E402
from fearl.train.imitation import Buffer, ImitationConfig, correct  # noqa: E402
from fearl.train.losses import imitation_loss, set_imitation_loss  # noqa: E402


def test_set_loss_is_cross_entropy_on_singletons_and_free_on_ties():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(16, 4, generator=g, dtype=torch.float64)
    y = torch.randint(4, (16,), generator=g)
    one = torch.nn.functional.one_hot(y, 4).bool()
    assert torch.allclose(set_imitation_loss(logits, one), imitation_loss(logits, y))
    # a policy that splits its mass between two equally good actions pays nothing for the split
    tie = torch.tensor([[True, False, True, False]])
    split = torch.tensor([[10.0, -10.0, 10.0, -10.0]])
    assert float(set_imitation_loss(split, tie)) < 1e-8
    assert float(imitation_loss(split, torch.tensor([0]))) > 0.69  # CE to the tie-break pays log 2
    # the set loss never exceeds the CE to any one member of the set
    big = torch.rand(16, 4, generator=g) < 0.5
    big[torch.arange(16), y] = True
    assert float(set_imitation_loss(logits, big)) <= float(imitation_loss(logits, y)) + 1e-12


def test_correct_counts_a_greedy_action_in_the_set():
    logits = torch.tensor([[0.0, 0.0, 5.0, 0.0], [5.0, 0.0, 0.0, 0.0]])
    sets = torch.tensor([[True, False, True, False], [False, True, False, False]])
    assert correct(logits, torch.tensor([0, 1]), sets).tolist() == [True, False]
    assert correct(logits, torch.tensor([0, 0]), None).tolist() == [False, True]


def test_buffer_sets_default_to_the_action_and_config_is_checked():
    import numpy as np

    buf = Buffer()
    obs = {"image": np.zeros((2, 2, 3), np.uint8), "instruction": "go", "safety": np.zeros(2)}
    buf.add(obs, 2, np.zeros(1))
    buf.add(obs, 0, np.zeros(1), np.array([True, False, False, True]))
    assert buf.action_sets(4).tolist() == [[False, False, True, False], [True, False, False, True]]
    with pytest.raises(ConfigError):
        ImitationConfig(labels="soft")
    with pytest.raises(ConfigError):
        ImitationConfig(expert_clearance=-5)
