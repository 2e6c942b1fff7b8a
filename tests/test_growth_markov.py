"""The ``"markov"`` growth criterion and the revisable decisions (:mod:`ghdbn_torch.models.occupancy`)
against independent references: the sequential urns written out, the CRP seating written out, and
enumeration of every single move."""
from __future__ import annotations

import copy
import itertools
import math

import pytest
import torch
from conftest import standardised_demos

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.emission import GaussianEmission
from ghdbn_torch.models.occupancy import (demo_moves, log_polya, markov_scores, partition_log_evidence,
                                          revise_assignment)


def sequential_markov(path: list[int], n: torch.Tensor, N: torch.Tensor, m: float, alpha: float) -> float:
    """log m + log p(path) with every frame's predictive written out: the first state from the occupancy urn
    (α/L + n), each move k→l from row k's urn (α θ̄(l) + N[k, l] + moves k→l so far) / (α + N[k].sum() + so far)."""
    L = n.shape[0]
    a = alpha / L + n
    theta = a / a.sum()
    total = math.log(m) + math.log(float(a[path[0]] / a.sum()))
    seen = torch.zeros(L, L, dtype=torch.float64)
    for k, j in zip(path[:-1], path[1:]):
        total += math.log(float((alpha * theta[j] + N[k, j] + seen[k, j]) / (alpha + N[k].sum() + seen[k].sum())))
        seen[k, j] += 1
    return total


@pytest.mark.parametrize("seed", range(4))
def test_markov_scores_are_the_sequential_urns_on_a_hard_path(seed):
    g = torch.Generator().manual_seed(seed)
    L, H, alpha, gamma = 4, 2, 3.0, 0.7
    n = torch.rand(H, L, generator=g, dtype=torch.float64) * 5
    N = torch.rand(H, L, L, generator=g, dtype=torch.float64) * 4
    sizes = torch.tensor([2.0, 3.0], dtype=torch.float64)
    path = torch.randint(0, L, (15,), generator=g).tolist()
    first = torch.nn.functional.one_hot(torch.tensor(path[0]), L).double()
    moves = torch.zeros(L, L, dtype=torch.float64)
    for k, j in zip(path[:-1], path[1:]):
        moves[k, j] += 1
    got = markov_scores(first, moves, n, N, sizes, alpha, gamma)
    want = [sequential_markov(path, n[h], N[h], float(sizes[h]), alpha) for h in range(H)]
    want.append(sequential_markov(path, torch.zeros(L, dtype=torch.float64), torch.zeros(L, L, dtype=torch.float64),
                                  gamma, alpha))  # the fresh XH: no counts, a uniform centre
    assert got.tolist() == pytest.approx(want, abs=1e-10)


def test_demo_moves_are_the_soft_two_slice_counts():
    r = torch.tensor([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.0, 0.25, 0.75]], dtype=torch.float64)
    m = demo_moves(r.clamp_min(1e-300).log())
    want = torch.zeros(3, 3, dtype=torch.float64)
    for t in range(1, 3):  # by hand: Σ_t r_{t−1}(k) r_t(l)
        for k in range(3):
            for j in range(3):
                want[k, j] += r[t - 1, k] * r[t, j]
    assert torch.allclose(m, want, atol=1e-12)
    assert float(m.sum()) == pytest.approx(2.0)  # T − 1 moves


def test_markov_criterion_in_the_model_is_the_comparison_it_reports(tmp_path):
    """Recomputed outside the model from its nodes, covariances and evidence; the moves evidence sums to
    T − 1 a demonstration, follows a merge and is saved."""
    demos, _ = standardised_demos(3, reps=4, seed=11, noise=0.1)
    model = GHDBN(3, growth="markov", scaling="none", dtype=torch.float64)
    checked, frames, removed = 0, {}, 0
    for _, d in demos:
        d = d.double()
        H = model.num_high_states
        if H >= 2 and not copy.deepcopy(model).itm.update_many(d):  # no ITM event: the same nodes score it
            logb = GaussianEmission(model.itm.nodes, model.scaled_covariances).log_prob(d)
            r1 = torch.softmax(logb[0], -1)
            w = markov_scores(r1, demo_moves(logb), model.evidence_occupancy, model.evidence_moves, model.high_count,
                              10.0, 1.0)
            r = model.learn(d)
            want = float(w[H] - w[:H].max()) / len(d)
            assert r.statistic == pytest.approx(want, abs=1e-9)
            assert r.created == (want > 0)
            checked += 1
        else:
            r = model.learn(d)
        frames[r.high_state] = frames.get(r.high_state, 0) + len(d) - 1
        removed += r.nodes_removed
    assert checked >= 3
    if removed == 0:  # a removed node takes its counts with it
        moves = model.evidence_moves.sum((-1, -2))
        assert moves.tolist() == pytest.approx([frames[h] for h in range(model.num_high_states)], abs=1e-6)
    path = tmp_path / "m.safetensors"
    model.save(path)
    assert torch.equal(GHDBN.load(path).evidence_moves, model.evidence_moves)
    if model.num_high_states >= 2:
        total = model.evidence_moves[0] + model.evidence_moves[1]
        model.merge_high(0, 1)
        assert torch.allclose(model.evidence_moves[0], total)


def test_moves_evidence_counts_every_move_once():
    """Each XH's moves evidence sums to Σ (T − 1) over its demonstrations (a run with no node removed: a
    removed node takes its counts with it)."""
    demos, _ = standardised_demos(3, reps=4, seed=4, noise=0.1)
    model = GHDBN(3, growth="markov", scaling="none", dtype=torch.float64)
    reports = [model.learn(d.double()) for _, d in demos]
    assert sum(r.nodes_removed for r in reports) == 0
    want = torch.zeros(model.num_high_states, dtype=torch.float64)
    for (_, d), r in zip(demos, reports):
        want[r.high_state] += len(d) - 1
    assert torch.allclose(model.evidence_moves.sum((-1, -2)), want, atol=1e-6)


def test_markov_gives_the_same_structure_in_any_units():
    """Raw features ×1e4 + 1e3 in float32 with the model's own scaling: the same XH sequence."""
    demos, _ = standardised_demos(3, reps=3, seed=4)
    model = GHDBN(3, growth="markov", scaling="none")
    ref = [model.learn(d).high_state for _, d in demos]
    model = GHDBN(3, growth="markov")
    assert [model.learn(d * 1e4 + 1e3).high_state for _, d in demos] == ref


# ---------------------------------------------------------------------------- the joint evidence, revised
def seated_urn(frames: list[list[int]], z: list[int], L: int, alpha: float, gamma: float) -> float:
    """log p(z, frames) by seating the demonstrations one at a time (m_k / (γ + i), or γ / (γ + i) for a new
    block) and drawing each frame from its block's urn (α/L + counts so far) / (α + frames so far)."""
    seen: dict[int, list[float]] = {}
    total = 0.0
    for i, (demo, k) in enumerate(zip(frames, z)):
        m = sum(1 for j in range(i) if z[j] == k)
        total += math.log((m if m else gamma) / (gamma + i))
        c = seen.setdefault(k, [0.0] * L)
        for s in demo:
            total += math.log((alpha / L + c[s]) / (alpha + sum(c)))
            c[s] += 1
    return total


@pytest.mark.parametrize("seed", range(3))
def test_partition_log_evidence_is_the_seating_and_the_urns(seed):
    g = torch.Generator().manual_seed(seed)
    L, N = 4, 5
    frames = [torch.randint(0, L, (int(torch.randint(2, 7, (1,), generator=g)),), generator=g).tolist()
              for _ in range(N)]
    counts = torch.stack([torch.bincount(torch.tensor(f), minlength=L).double() for f in frames])
    for z in ([0, 0, 1, 1, 2], [0, 1, 0, 2, 1], [0, 0, 0, 0, 0]):
        assert partition_log_evidence(counts, z, 2.0, 0.5) == pytest.approx(seated_urn(frames, z, L, 2.0, 0.5),
                                                                            abs=1e-10)


def _moves(z: list[int], births: bool):
    """Every partition one reassignment (into a block others hold; or a new one with births) or one merge away."""
    blocks = sorted(set(z))
    for i in range(len(z)):
        held = sorted({z[j] for j in range(len(z)) if j != i})
        for k in held + ([max(z) + 1] if births else []):
            if k != z[i]:
                yield z[:i] + [k] + z[i + 1:]
    for a, b in itertools.combinations(blocks, 2):
        yield [a if v == b else v for v in z]


@pytest.mark.parametrize("births", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_revised_partition_is_a_local_optimum_above_where_it_started(seed, births):
    g = torch.Generator().manual_seed(seed)
    N, L = 7, 6
    counts = torch.rand(N, L, generator=g, dtype=torch.float64) ** 3 * 20
    start = torch.randint(0, 3, (N,), generator=g).tolist()
    z = revise_assignment(counts, start, 4.0, 1.0, births=births)
    now = partition_log_evidence(counts, z, 4.0, 1.0)
    assert now >= partition_log_evidence(counts, start, 4.0, 1.0) - 1e-9
    assert all(partition_log_evidence(counts, y, 4.0, 1.0) <= now + 1e-9 for y in _moves(z, births))
    order: dict[int, int] = {}
    assert z == [order.setdefault(v, len(order)) for v in z]  # numbered by first appearance


def test_revision_undoes_an_early_wrong_split_and_a_wrong_join():
    """Three actions on disjoint states, three demonstrations each: a split and a misplaced demonstration
    are put right (the partition the enumeration of all of them finds best)."""
    L = 6
    proto = [torch.tensor([9.0, 9, 0, 0, 0, 0]), torch.tensor([0, 0, 9.0, 9, 0, 0]), torch.tensor([0, 0, 0, 0, 9.0, 9])]
    truth = [0, 0, 0, 1, 1, 1, 2, 2, 2]
    counts = torch.stack([proto[k] + torch.tensor([1.0, 0, 0, 0, 0, 0]) * (i % 2) for i, k in enumerate(truth)])
    start = [0, 3, 0, 1, 1, 0, 2, 2, 2]  # demo 1 split off, demo 5 joined to the first action
    got = revise_assignment(counts, start, 10.0, 1.0)
    assert got == truth
    assert L == counts.shape[1]


def test_revise_checks_its_input():
    with pytest.raises(ValueError, match="2 labels for 3"):
        revise_assignment(torch.ones(3, 2), [0, 0], 1.0, 1.0)
    with pytest.raises(ValueError, match="2 labels for 3"):
        partition_log_evidence(torch.ones(3, 2), [0, 0], 1.0, 1.0)


def test_map_first_revised_is_the_revision_of_the_decisions_on_the_learned_map():
    """map_first_structure(revise=True) = revise_assignment of map_first_structure's decisions, with each
    demonstration's counts taken on the scratch model's nodes and covariances as learning left them; the
    generator's actions on the synthetic source; refused under another criterion."""
    from ghdbn_torch.models.learning import map_first_structure
    from ghdbn_torch.models.occupancy import demo_counts

    demos, _ = standardised_demos(3, reps=3, seed=4)
    train = [d for _, d in demos]
    scratch = GHDBN(3, growth="occupancy", scaling="none")
    plain = map_first_structure(scratch, train)
    em = GaussianEmission(scratch.itm.nodes, scratch.scaled_covariances)
    counts = torch.stack([demo_counts(em.log_prob(d)) for d in train])
    want = revise_assignment(counts, plain, 10.0, 1.0)
    got = map_first_structure(GHDBN(3, growth="occupancy", scaling="none"), train, revise=True)
    assert got == want == [k for k, _ in demos]
    with pytest.raises(ValueError, match="growth='occupancy'"):
        map_first_structure(GHDBN(3, growth="markov", scaling="none"), train, revise=True)


def test_the_protocol_learns_with_the_revised_structure_when_asked():
    from ghdbn_torch.experiments.protocol import learn_demos
    from ghdbn_torch.models.learning import map_first_structure

    demos, _ = standardised_demos(3, reps=3, seed=5)
    train = [d for _, d in demos]
    kw = {"growth": "occupancy", "scaling": "none"}
    decided = map_first_structure(GHDBN(3, **kw), train, revise=True)
    got = learn_demos(train, {**kw, "structure": "map-first-revised"})
    assert got.assignment == decided


def test_log_polya_of_nothing_is_zero():
    """The identity the revision's merge gains rest on: no frames, probability one."""
    assert float(log_polya(torch.zeros(3, dtype=torch.float64), torch.ones(3, dtype=torch.float64))) == 0.0
