"""benchmarks/refine_ridge.py's label-free choices of the ridge: the rules on validation scores written by hand, and
the validation itself on two actions far apart (every held-out frame recognised, at every ridge)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import benchmark_module


@pytest.fixture(scope="module")
def rr():
    yield from benchmark_module("refine_ridge")


def test_rules_pick_the_best_the_larger_on_ties_and_the_largest_within_one_standard_error(rr):
    base = {r: [0.5, 0.5, 0.5, 0.5] for r in rr.RIDGES}
    assert rr.choose(base, "cv best") == max(rr.RIDGES)  # all tied: the larger
    clear = {**base, 0.01: [0.9, 0.9, 0.9, 0.9]}  # better by 0.4 with no spread: nothing is within one SE
    assert rr.choose(clear, "cv best") == 0.01 and rr.choose(clear, "cv one-SE") == 0.01
    noisy = {**base, 0.01: [0.62, 0.40, 0.61, 0.41], 0.1: [0.50, 0.52, 0.49, 0.50]}
    # 0.01 is best on the mean (0.51 against 0.5025 for 0.1, 0.5 for the rest); its paired differences from 0.2 are
    # (0.12, -0.10, 0.11, -0.09), mean 0.01, below their standard error (about 0.06): 0.2, the largest, is within
    d = np.array(noisy[0.01]) - np.array(noisy[0.2])
    assert d.mean() <= d.std(ddof=1) / 2
    assert rr.choose(noisy, "cv best") == 0.01 and rr.choose(noisy, "cv one-SE") == 0.2
    assert rr.choose({r: [] for r in rr.RIDGES}, "cv best") == rr.DEFAULT_RIDGE
    with pytest.raises(ValueError, match="rule must be one of"):
        rr.choose(clear, "cv worst")


def test_validation_recognises_every_held_out_frame_of_two_distant_actions(rr):
    from ghdbn_torch.experiments.protocol import learn_demos

    g = np.random.default_rng(0)
    demos, labels = [], []
    for a, centre in enumerate(([-4.0, 0.0], [4.0, 0.0])):
        for _ in range(3):
            demos.append(torch.tensor(np.asarray(centre) + 0.3 * g.standard_normal((25, 2))))
            labels.append(a)
    model = learn_demos(demos, {"dtype": torch.float64, "structure": labels}).model
    scores = rr.cv_scores(model, demos, labels, {"states": 2}, seed=0)
    assert set(scores) == set(rr.RIDGES)
    for r, v in scores.items():
        assert len(v) == rr.FOLDS * rr.ORDERS  # three folds of one held-out demonstration per action, three orders
        assert v == pytest.approx([1.0] * len(v)), r
    one_each = rr.cv_scores(model, demos[:1] + demos[3:4], [0, 1], {"states": 2}, seed=0)
    assert all(v == [] for v in one_each.values())  # nothing to hold out
