"""Bounded cost: the cap on XH states, ``max_high_states`` (issue 13, item 9).

Without a cap a stream of novel inputs grows XH without a bound (the probe: 36 XH after 1,910
random walks, learning slowing from about 2,500 to 800 frames/s). At the cap a demonstration the
growth test would give a new XH goes to the best existing XH instead, the report says so and the
model warns once.
"""
from __future__ import annotations

import math
import warnings

import pytest
import torch

from ghdbn_torch import GHDBN


def distinct_demos(n: int = 5, seed: int = 0) -> list[torch.Tensor]:
    """n short sweeps around a circle of radius 6, each in its own place and direction (D = 2)."""
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0, 1, 40)[:, None]
    out = []
    for k in range(n):
        a = 2 * math.pi * k / n
        centre = 6 * torch.tensor([math.cos(a), math.sin(a)])
        out.append(centre + 2 * s * torch.tensor([math.cos(a + 1), math.sin(a + 1)])
                   + 0.05 * torch.randn(40, 2, generator=g))
    return out


def learn_all(model: GHDBN, demos):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reports = [model.learn(d) for d in demos]
    return reports, [w for w in caught if "max_high_states" in str(w.message)]


def same(a: GHDBN, b: GHDBN) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


@pytest.mark.parametrize("growth", ["adapt", "prequential", "occupancy"])
def test_at_the_cap_a_new_action_goes_to_the_best_existing_state(growth):
    demos = distinct_demos()
    free = GHDBN(2, growth=growth)
    free_reports, _ = learn_all(free, demos)
    assert free.num_high_states == 5 and all(r.created for r in free_reports), "each demo is new without a cap"
    model = GHDBN(2, growth=growth, max_high_states=2)
    reports, warned = learn_all(model, demos)
    assert model.num_high_states == 2
    assert len(warned) == 1, "warned once per model"
    assert [r.created for r in reports] == [True, True, False, False, False]
    assert [r.growth_capped for r in reports] == [False, False, True, True, True]
    for r in reports[2:]:
        assert r.num_high_states == 2
        if growth == "adapt":  # the growth test asked for a new XH; the demo went to the one it compared with
            assert r.statistic > model.config["growth_threshold"]
            assert r.high_state == r.scores.index(max(r.scores))
        else:
            assert r.statistic > 0
    # more capped demonstrations: still one warning
    _, again = learn_all(model, distinct_demos(seed=1)[2:])
    assert not again and model.num_high_states == 2


def test_a_cap_not_reached_changes_nothing():
    demos = distinct_demos(4)
    a, b = GHDBN(2), GHDBN(2, max_high_states=4)
    ra, _ = learn_all(a, demos)
    rb, warned = learn_all(b, demos)
    assert same(a, b) and not warned and not any(r.growth_capped for r in rb)
    assert [r.high_state for r in ra] == [r.high_state for r in rb]


def test_creating_a_state_by_hand_at_the_cap_is_refused():
    model = GHDBN(2, max_high_states=1)
    d0, d1 = distinct_demos(2)
    model.learn(d0)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(ValueError, match="max_high_states=1"):
        model.learn(d1, high_state=1)
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    assert model.learn(d1, high_state=0).high_state == 0


def test_the_cap_is_saved_and_older_files_load_without_it(tmp_path):
    model = GHDBN(2, max_high_states=3)
    learn_all(model, distinct_demos(2))
    model.save(tmp_path / "capped.ghdbn")
    assert GHDBN.load(tmp_path / "capped.ghdbn").config["max_high_states"] == 3
    old = GHDBN(2)
    learn_all(old, distinct_demos(2))
    del old.config["max_high_states"]  # a file written before the setting existed
    old.save(tmp_path / "old.ghdbn")
    back = GHDBN.load(tmp_path / "old.ghdbn")
    assert back.config["max_high_states"] is None
    assert torch.equal(back.filter(distinct_demos(1)[0]), old.filter(distinct_demos(1)[0]))
