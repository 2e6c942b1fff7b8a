"""benchmarks/structure_ceiling.py's clusterers: DTW against brute force over every warping path, the
cross-likelihood distances against direct hmmlearn and GHDBN scores, and two well-separated groups found exactly."""
from __future__ import annotations

import itertools
import numpy as np
import pytest
import torch

from conftest import benchmark_module


@pytest.fixture(scope="module")
def sc():
    yield from benchmark_module("structure_ceiling")


def _brute_dtw(a: np.ndarray, b: np.ndarray) -> float:
    """The least path cost over every monotone warping path, each path enumerated explicitly."""
    n, m = len(a), len(b)
    best = np.inf

    def walk(i, j, total):
        nonlocal best
        total += float(((a[i] - b[j]) ** 2).sum())
        if (i, j) == (n - 1, m - 1):
            best = min(best, total)
            return
        for di, dj in ((1, 0), (0, 1), (1, 1)):
            if i + di < n and j + dj < m:
                walk(i + di, j + dj, total)

    walk(0, 0, 0.0)
    return best / (n + m)


def test_dtw_equals_brute_force(sc):
    rng = np.random.default_rng(0)
    for n, m in itertools.product(range(1, 5), repeat=2):
        a, b = rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
        assert sc.dtw(a, b) == pytest.approx(_brute_dtw(a, b), rel=1e-10, abs=1e-12), (n, m)
        assert sc.dtw(a, b) == pytest.approx(sc.dtw(b, a), rel=1e-10, abs=1e-12)
    x = rng.normal(size=(3, 2))
    assert sc.dtw(x, x) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="dtw needs"):
        sc.dtw(np.zeros((2, 2)), np.zeros((2, 3)))


def _demos(rng, groups=((0.0, 4), (6.0, 4)), dim=2, frames=(20, 30)):
    out, labels = [], []
    for g, (offset, count) in enumerate(groups):
        for _ in range(count):
            T = int(rng.integers(*frames))
            t = np.linspace(0, 1, T)[:, None]
            shape = np.sin(2 * np.pi * t * (1 + g)) * np.ones((1, dim))
            out.append(offset + shape + 0.1 * rng.normal(size=(T, dim)))
            labels.append(f"a{g}")
    return out, labels


def test_hmm_distance_symmetric_zero_diagonal_and_hmmlearn_scores(sc):
    from hmmlearn.hmm import GaussianHMM

    rng = np.random.default_rng(1)
    demos, _ = _demos(rng, groups=((0.0, 2), (3.0, 2)))
    L, failures = sc.hmm_loglik(demos, seed=3)
    assert not failures and np.isfinite(L).all()
    for i, j in ((0, 0), (1, 2), (3, 0)):  # each entry is hmmlearn's own score of demo j under demo i's HMM, per frame
        hmm = GaussianHMM(**sc.HMM_SETTINGS, random_state=3).fit(demos[i])
        assert L[i, j] == pytest.approx(hmm.score(demos[j]) / len(demos[j]), rel=1e-9)
    d = sc.cross_distance(L)
    np.testing.assert_allclose(d, d.T)
    np.testing.assert_array_equal(np.diag(d), 0.0)
    assert d[0, 1] == pytest.approx(((L[0, 0] - L[0, 1]) + (L[1, 1] - L[1, 0])) / 2)
    assert d[0, 2] > d[0, 1]  # another group's demonstration is further than its own group's


def test_ghdbn_distance_symmetric_zero_diagonal_and_demonstration_likelihood(sc):
    from ghdbn_torch.experiments.data import standardiser
    from ghdbn_torch.models.select import demonstration_log_likelihood

    rng = np.random.default_rng(2)
    demos, _ = _demos(rng, groups=((0.0, 2), (3.0, 1)), frames=(15, 20))
    train = [torch.as_tensor(x, dtype=torch.float32) for x in demos]
    mean, std = standardiser(train)
    scaling = {"scaling": "fixed", "feature_mean": mean.tolist(), "feature_std": std.tolist()}
    L, xh, model = sc.ghdbn_loglik(train, scaling)
    assert xh == [0, 1, 2] and model.num_high_states == 3
    d = sc.cross_distance(L)
    np.testing.assert_allclose(d, d.T)
    np.testing.assert_array_equal(np.diag(d), 0.0)
    prior = torch.log(model.params().high_init.double()).numpy()
    for j, y in enumerate(train):  # mixed over the XH by their prior, the per-XH figures give the library's own
        mixed = np.logaddexp.reduce(prior + L[:, j] * len(y))
        assert mixed == pytest.approx(demonstration_log_likelihood(model, y), rel=1e-4, abs=1e-3)


def test_separated_groups_exact_with_k(sc):
    from ghdbn_torch.experiments.metrics import structure_report

    rng = np.random.default_rng(4)
    demos, labels = _demos(rng)
    order = rng.permutation(len(demos))  # groups interleaved
    demos, labels = [demos[i] for i in order], [labels[i] for i in order]
    dtw_assign, bad = sc.cut(sc.dtw_matrix(demos), 2)
    L, failures = sc.hmm_loglik(demos, seed=0)
    hmm_assign, _ = sc.cut(sc.cross_distance(L), 2)
    assert bad == 0 and not failures
    for assignment in (dtw_assign, sc.ward_moments(demos, 2), hmm_assign):
        st = structure_report(assignment, labels)
        assert st["exact"] and st["adjusted_rand"] == pytest.approx(1.0), assignment
    assert sc.one_nn_accuracy(sc.dtw_matrix(demos), labels) == 1.0
    wrong = sc.cut(sc.dtw_matrix(demos), 3)[0]  # K too large splits a group: not exact
    assert not structure_report(wrong, labels)["exact"]


def test_cut_handles_negative_and_infinite_distances(sc):
    d = np.array([[0.0, -1.0, 5.0], [-1.0, 0.0, np.inf], [5.0, np.inf, 0.0]])
    assignment, bad = sc.cut(d, 2)
    assert bad == 2
    assert assignment[0] == assignment[1] != assignment[2]


def test_demos_per_class_draws_that_many_recordings_and_is_refused_where_it_cannot_apply(sc):
    """``--demos-per-class`` reaches the recorded sources' splits (N recordings of every class), is written into the
    sources' descriptions, and is refused (argparse exit 2) without ``--out`` or with a source that draws its
    demonstrations from the seed. (The test activities come from the same seeded stream after the demonstrations,
    so they differ with N: a comparison across N is over the same distribution, not the same chains.)"""
    import argparse
    from collections import Counter

    pytest.importorskip("aeon")
    import robustness

    own, more = (robustness._make("aeon-gunpoint", 100, False, n)[0] for n in (3, 5))
    assert set(Counter(own.train_labels).values()) == {3} and set(Counter(more.train_labels).values()) == {5}
    assert len(more.tests) == len(own.tests) == 16  # GunPoint's max_tests
    assert "5 TRAIN" in robustness.source_about("aeon-gunpoint", 5)
    assert robustness.source_about("aeon-gunpoint") == robustness.SOURCES["aeon-gunpoint"]["about"]
    assert robustness.source_about("tabletop-tracks", 5) == robustness.SOURCES["tabletop-tracks"]["about"]

    def parse(argv):
        ap = argparse.ArgumentParser()
        ap.add_argument("--sources", nargs="+", default=list(robustness.SOURCES))
        ap.add_argument("--out")
        robustness.add_demos_argument(ap)
        args = ap.parse_args(argv)
        robustness.check_demos_argument(ap, args)
        return args

    assert parse([]).demos_per_class == 3
    recorded = ["--sources", *robustness.RECORDED]
    assert parse(["--demos-per-class", "10", "--out", "x.json", *recorded]).demos_per_class == 10
    for argv in (["--demos-per-class", "10", "--sources", "aeon-gunpoint"],
                 ["--demos-per-class", "10", "--out", "x.json"],
                 ["--demos-per-class", "0", "--out", "x.json", "--sources", "aeon-gunpoint"]):
        with pytest.raises(SystemExit) as e:
            parse(argv)
        assert e.value.code == 2
