"""The recognition protocol: training-only naming, structure metrics, the tuned baseline."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from ghdbn_torch.experiments.metrics import adjusted_rand, structure_report
from ghdbn_torch import GHDBN
from ghdbn_torch.experiments.data import standardiser
from ghdbn_torch.experiments.protocol import (BATCH_STRUCTURE, SHARED_MAP, Split, learn_demos, name_states,
                                           protocol_settings, run_protocol)
from ghdbn_torch.models.learning import map_first_structure
from ghdbn_torch.synthetic import synthetic_action


def _rand_index(a, b) -> float:
    pairs = list(itertools.combinations(range(len(a)), 2))
    return np.mean([(a[i] == a[j]) == (b[i] == b[j]) for i, j in pairs])


@pytest.mark.parametrize("a,b", [([0, 0, 0, 1, 1, 2], [0, 0, 1, 1, 2, 2]), ([0, 1, 0, 1, 2, 2], [1, 1, 0, 0, 0, 2]),
                                 ([0, 0, 1, 1, 1, 1], [2, 2, 2, 0, 0, 1])])
def test_adjusted_rand_is_rand_index_corrected_by_its_permutation_mean(a, b):
    """ARI = (RI − E RI) / (1 − E RI), E over every permutation of one labeling: the
    hypergeometric model the closed form assumes, computed here by enumeration."""
    a, b = np.array(a), np.array(b)
    ri = _rand_index(a, b)
    expected = np.mean([_rand_index(a, b[list(p)]) for p in itertools.permutations(range(len(b)))])
    assert adjusted_rand(a, b) == pytest.approx((ri - expected) / (1 - expected), abs=1e-12)
    assert adjusted_rand(a, a) == 1.0 and adjusted_rand(a, 5 - a) == 1.0


def test_structure_report_cases():
    exact = structure_report([2, 2, 0, 0, 1], ["a", "a", "b", "b", "c"])
    assert exact["exact"] and exact["num_xh"] == 3 and exact["adjusted_rand"] == 1.0
    split = structure_report([0, 1, 2, 2], ["a", "a", "b", "b"])  # an action over two XH
    assert not split["exact"] and split["num_xh"] == 3 and split["adjusted_rand"] < 1
    folded = structure_report([0, 0, 0, 1], ["a", "b", "b", "c"])  # one XH holds two actions
    assert not folded["exact"] and folded["num_xh"] == 2
    assert folded["assignment"] == [["a", 0], ["b", 0], ["b", 0], ["c", 1]]
    with pytest.raises(ValueError, match="assignments"):
        structure_report([0], ["a", "b"])


def _split(seed: int, per_action: int = 2) -> Split:
    g = torch.Generator().manual_seed(seed)
    kinds = (0, 1, 2)
    train, labels = [], []
    for k in kinds:
        for _ in range(per_action):
            train.append(synthetic_action(k, g, length=60))
            labels.append(k)
    tests, tl = [], []
    for order in ((0, 1, 2), (2, 0, 1)):
        parts = [synthetic_action(k, g, length=50) for k in order]
        tests.append(torch.cat(parts))
        tl.append(np.concatenate([np.full(len(p), k) for p, k in zip(parts, order)]))
    return Split(actions=("a", "b", "c"), train=train, train_labels=labels, tests=tests, test_labels=tl)


def test_no_test_label_enters_a_prediction():
    """Scrambling the test labels changes the score, never the naming or the predictions."""
    sp = _split(0)
    r = run_protocol(sp, baseline=False)
    rng = np.random.default_rng(0)
    scrambled = Split(**{**sp.__dict__, "test_labels": [rng.permutation(v) for v in sp.test_labels]})
    r2 = run_protocol(scrambled, baseline=False)
    assert r["naming"] == "train" and r["mapping"] == r2["mapping"]
    assert r["structure"] == r2["structure"]
    # the oracle naming (test labels) can only match or beat the training naming on the true labels
    assert r["mean_diagonal_oracle_naming"] >= r["mean_diagonal"] - 1e-12


def test_names_follow_the_demonstrations_assigned():
    sp = _split(1)
    r = run_protocol(sp, baseline=False, keep=True)
    st = r["structure"]
    for _, h in st["assignment"]:
        demos_of_h = [a for a, k in st["assignment"] if k == h]
        assert r["mapping"][h] == max(set(demos_of_h), key=demos_of_h.count)
    # an XH no demonstration ended in is named by the training frames it claims
    model = r["state"].model
    names = name_states(model, [0] * len(sp.train), sp.train_labels, sp.train, 3)
    assert names[0] == 0  # the majority of "all demos in XH 0" is the first action seen, on a tie
    for h in range(1, model.num_high_states):
        wins = np.zeros(3)
        for x, a in zip(sp.train, sp.train_labels):
            pred = model.filter(x).argmax(-1).numpy()
            wins[a] += (pred == h).sum()
        assert names[h] == (int(wins.argmax()) if wins.max() > 0 else None)


def test_split_is_checked():
    sp = _split(2)
    with pytest.raises(ValueError, match="labels must index"):
        run_protocol(Split(**{**sp.__dict__, "train_labels": [0, 0, 1, 1, 2, 7]}), baseline=False)
    with pytest.raises(ValueError, match="one D"):
        run_protocol(Split(**{**sp.__dict__, "tests": [sp.tests[0][:, :2], sp.tests[1]]}), baseline=False)
    with pytest.raises(ValueError, match="no training demonstration"):
        run_protocol(Split(**{**sp.__dict__, "scored": (0, 1, 2), "train": sp.train[:4],
                              "train_labels": sp.train_labels[:4]}), baseline=False)


def _correlated(rng, sign: float, n: int = 120) -> np.ndarray:
    """Two classes with the same marginals, told apart only by the sign of their correlation."""
    z = rng.normal(size=(n, 2))
    return np.c_[z[:, 0], sign * 0.95 * z[:, 0] + 0.31 * z[:, 1]]


def test_baseline_filter_and_emission_against_a_direct_forward():
    pytest.importorskip("hmmlearn")
    from scipy.special import logsumexp
    from scipy.stats import multivariate_normal

    from ghdbn_torch.experiments.baseline import HMMBaseline

    rng = np.random.default_rng(0)
    demos = {0: [_correlated(rng, 1.0) for _ in range(2)], 1: [_correlated(rng, -1.0) for _ in range(2)]}
    b = HMMBaseline(num_states=2, covariance_type="full", switch=0.05).fit(demos)
    x = np.concatenate([_correlated(rng, 1.0, 40), _correlated(rng, -1.0, 40), [[40.0, -40.0]]])
    logb = b._log_emission(x)
    covs = b.chol @ np.swapaxes(b.chol, 1, 2)
    ref = np.stack([multivariate_normal(b.means[k], covs[k]).logpdf(x) for k in range(len(b.means))], 1)
    np.testing.assert_allclose(logb, ref, rtol=1e-9, atol=1e-9)
    # the forward recursion in log space, written out
    la = b.log_start + logb[0]
    direct = []
    for t in range(len(x)):
        if t:
            la = logsumexp(la[:, None] + b.log_trans, axis=0) + logb[t]
        p = np.exp(la - logsumexp(la))
        direct.append([p[b.class_of == c].sum() for c in range(2)])
    np.testing.assert_allclose(b.filter(x), direct, atol=1e-9)


def test_tuning_uses_the_training_demonstrations_and_picks_what_they_need():
    """Classes told apart only by their correlation: cross-validation on the training demos must
    choose full covariances, and the refit must recognise chained held-out data of the same kind."""
    pytest.importorskip("hmmlearn")
    from ghdbn_torch.experiments.baseline import tune_baseline

    rng = np.random.default_rng(1)
    demos = [_correlated(rng, s) for s in (1.0, 1.0, 1.0, -1.0, -1.0, -1.0)]
    b = tune_baseline(demos, [0, 0, 0, 1, 1, 1], seed=0, states=(2, 3), switches=(0.01, 0.1))
    t = b.tuning
    assert t["chosen"]["covariance_type"] == "full"
    assert t["validation"].startswith("leave-one-demonstration-out")
    assert len(t["grid"]) == 2 * 2 * 2
    assert t["cv_mean_diagonal"] == max(g["cv_mean_diagonal"] for g in t["grid"])
    assert b.settings()["covariance_type"] == "full" and b.settings()["states_per_class"] in (2, 3)
    x = np.concatenate([_correlated(rng, 1.0, 200), _correlated(rng, -1.0, 200)])
    y = np.r_[np.zeros(200), np.ones(200)]
    assert (b.filter(x).argmax(1) == y).mean() > 0.8


def test_scaling_given_from_training_equals_standardising_first():
    """The model given the training frames' statistics as its fixed scaling learns what it learns
    from frames the protocol standardised itself; the split's units do not matter."""
    sp = _split(3)
    a = run_protocol(sp, baseline=False, scaling="train")
    b = run_protocol(sp, baseline=False, scaling="standardise")
    assert a["structure"] == b["structure"] and a["num_low_states"] == b["num_low_states"]
    assert a["mean_diagonal"] == pytest.approx(b["mean_diagonal"], abs=1e-6)
    moved = Split(**{**sp.__dict__, "train": [x * 250.0 + 40.0 for x in sp.train],
                     "tests": [x * 250.0 + 40.0 for x in sp.tests]})
    c = run_protocol(moved, baseline=False, scaling="train")
    assert c["structure"] == a["structure"] and c["mean_diagonal"] == pytest.approx(a["mean_diagonal"], abs=1e-6)
    with pytest.raises(ValueError, match="scaling must be one of"):
        run_protocol(sp, baseline=False, scaling="raw")


def test_protocol_settings_leave_named_choices_alone():
    """The protocol decides the structure only where the settings name neither a structure nor a criterion, and
    only with a scaling that stays put."""
    assert protocol_settings(None) == BATCH_STRUCTURE == protocol_settings({}, "standardise")
    # keeping the shared map (refine None, or its emissions named: specialise, tune) gives the protocol's shared-map
    # default, which tunes the map; refine would replace it
    assert "refine" in BATCH_STRUCTURE and "refine" not in SHARED_MAP and SHARED_MAP["tune"] == "auto"
    assert protocol_settings({"specialise": "auto"}) == {**SHARED_MAP, "specialise": "auto"}
    assert protocol_settings({"tune": ["sharp rows"]}) == {**SHARED_MAP, "tune": ["sharp rows"]}
    assert protocol_settings({"refine": None}) == {**SHARED_MAP, "refine": None}
    assert protocol_settings({"tune": None}) == {**BATCH_STRUCTURE, "tune": None}
    assert protocol_settings({"refine": 5}) == {**BATCH_STRUCTURE, "refine": 5}
    for named in ({"growth": "spread"}, {"structure": "online"}, {"structure": "map-first", "growth": "occupancy"}):
        assert protocol_settings(named) == named
    assert protocol_settings({}, "model") == {}  # a map laid first cannot follow an online scaling
    # the default's minimax regret holds nothing out: two demonstrations are enough for it
    assert BATCH_STRUCTURE["growth_score"] == "regret"
    assert protocol_settings({}, "train", 2) == BATCH_STRUCTURE == protocol_settings({}, "train", 3)
    # a held-out score with fewer demonstrations than folds: nothing to hold out, the GHDBN's own criterion decides
    held = {"growth_score": "log_likelihood"}
    fixed = {k: v for k, v in BATCH_STRUCTURE.items() if k != "growth_score"}
    assert protocol_settings(held, "train", 2) == {**fixed, "growth": GHDBN(obs_dim=1).config["growth"]}
    assert protocol_settings(held, "train", 3) == {**BATCH_STRUCTURE, **held}


def test_two_demonstrations_are_learned_with_the_protocols_default():
    """A split with fewer training demonstrations than a cross-validation would have folds is learned, not refused:
    the default's minimax regret chooses the criterion on both; with a held-out score named, the structure is
    decided on both under the model's default criterion; either is recorded."""
    sp = _split(5, per_action=1)
    two = Split(**{**sp.__dict__, "actions": ("a", "b"), "train": sp.train[:2], "train_labels": [0, 1],
                   "tests": [sp.tests[0][:100]], "test_labels": [sp.test_labels[0][:100]]})  # actions a, b
    r = run_protocol(two, baseline=False)
    assert r["settings"] == BATCH_STRUCTURE
    assert r["growth_selected"]["score"] == "regret" and r["growth_selected"]["growth"] in ("spread", "gaussian")
    assert r["num_high_states"] == len(set(h for _, h in r["structure"]["assignment"]))
    held = run_protocol(two, {"growth_score": "log_likelihood"}, baseline=False)
    fixed = {k: v for k, v in BATCH_STRUCTURE.items() if k != "growth_score"}
    assert held["settings"] == {**fixed, "growth": GHDBN(obs_dim=1).config["growth"]}
    assert held["num_high_states"] == len(set(h for _, h in held["structure"]["assignment"]))


def test_default_structure_is_decided_on_every_demonstration():
    """run_protocol's default learns what learn_demos learns with BATCH_STRUCTURE named, and its XH are the ones
    map_first_structure decides on all the demonstrations (revised), an independent call; naming
    ``"structure": "online"`` learns demonstration by demonstration, as GHDBN.learn in a loop does."""
    sp = _split(4, per_action=3)
    r = run_protocol(sp, baseline=False)
    assert r["settings"] == BATCH_STRUCTURE
    mean, std = standardiser(sp.train)
    fixed = {"scaling": "fixed", "feature_mean": mean.tolist(), "feature_std": std.tolist()}
    named = learn_demos(list(sp.train), {**fixed, **BATCH_STRUCTURE})
    assert [h for _, h in r["structure"]["assignment"]] == named.assignment
    chosen = named.model.growth_selected["growth"]
    scratch = GHDBN(obs_dim=sp.train[0].shape[1], **fixed, growth=chosen)
    assert named.assignment == map_first_structure(scratch, list(sp.train), revise=True)
    online = run_protocol(sp, {"structure": "online"}, baseline=False)
    assert online["settings"] == {"structure": "online"}
    loop = GHDBN(obs_dim=sp.train[0].shape[1], **fixed)
    hs = [loop.learn(x).high_state for x in sp.train]
    assert online["num_high_states"] == loop.num_high_states and len(set(hs)) <= loop.num_high_states
