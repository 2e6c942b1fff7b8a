"""The prequential growth criterion: its score against brute force, its evidence, and its decisions."""
import copy
import inspect
import itertools
import math

import pytest
import torch
from conftest import standardised_demos

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.online_em import EMSettings, LowParams, em_pass
from ghdbn_torch.models import cpt
from ghdbn_torch.models.growth import (EVIDENCE_BUFFERS, TRANSITION_EVIDENCE, evidence_after_event, evidence_counts,
                                       evidence_params, should_grow)
from ghdbn_torch.models.itm import ADD_NODE, REMOVE_EDGE, REMOVE_NODE, ItmEvent
from ghdbn_torch.synthetic import synthetic_action

# the features below are standardised already: keep the model from rescaling them, where it can
NO_SCALING = {"scaling": "none"} if "scaling" in inspect.signature(GHDBN.__init__).parameters else {}


def tiny_chain(seed: int, L: int = 3, T: int = 5):
    """Random CPTs on a chain with one missing move, counts, and emission log-probs (float64)."""
    g = torch.Generator().manual_seed(seed)
    allowed = torch.ones(L, L, dtype=torch.bool)
    allowed[0, L - 1] = allowed[L - 1, 0] = False
    trans = cpt.normalise(torch.rand(L, L, generator=g, dtype=torch.float64) * allowed)
    p = LowParams(cpt.normalise(torch.rand(L, generator=g, dtype=torch.float64) + 0.1), trans,
                  0.05 + 0.3 * torch.rand(L, generator=g, dtype=torch.float64),
                  torch.tensor(2.0, dtype=torch.float64), 3.0 * torch.rand(L, generator=g, dtype=torch.float64),
                  3.0 * torch.rand(L, generator=g, dtype=torch.float64))
    logb = torch.randn(T, L, generator=g, dtype=torch.float64) * 1.5
    return p, logb, allowed


def brute_force(p: LowParams, logb: torch.Tensor, eta: float, c0: float = 1.0):
    """EM(η) by the rule, entry by entry, with every posterior and predictive summed over all XL paths.

    Frame t is predicted by the parameters as they stood before it (those are frozen in each path's
    weight once used). Returns (score, final parameters, soft counts (starts, moves, ends) seen)."""
    T, L = logb.shape
    b = logb.exp().tolist()
    init, trans, end = p.init.tolist(), p.trans.tolist(), p.end.tolist()
    c_init, c_trans, c_end = float(p.init_count), p.trans_count.tolist(), p.end_count.tolist()

    def rate(c):
        return max(1.0 / (c + c0), eta)

    w = {(x,): init[x] * b[0][x] for x in range(L)}  # path -> weight, with the parameters of its time
    score = math.log(sum(w.values()))
    z = sum(w.values())
    a1 = [sum(v for k, v in w.items() if k[-1] == x) / z for x in range(L)]
    c_init += 1.0
    init = [init[x] + rate(c_init) * (a1[x] - init[x]) for x in range(L)]
    starts, moves, ends = a1, [[0.0] * L for _ in range(L)], None
    for t in range(1, T):
        prev = sum(w.values())
        w = {k + (x,): v * (1 - end[k[-1]]) * trans[k[-1]][x] * b[t][x] for k, v in w.items() for x in range(L)}
        z = sum(w.values())
        score += math.log(z / prev)  # log p(y_t, EL_{t-1} = 0 | y_<t)
        xi = [[sum(v for k, v in w.items() if k[-2] == i and k[-1] == j) / z for j in range(L)] for i in range(L)]
        for i in range(L):
            gamma = sum(xi[i])
            c_trans[i] += gamma
            c_end[i] += gamma
            r, re = rate(c_trans[i]), rate(c_end[i])
            trans[i] = [trans[i][j] * (1 - r * gamma) + r * xi[i][j] for j in range(L)]
            end[i] = end[i] * (1 - re * gamma)
            moves[i] = [moves[i][j] + xi[i][j] for j in range(L)]
    z = sum(w.values())
    zend = sum(v * end[k[-1]] for k, v in w.items())
    score += math.log(zend / z)  # log P(EL_T = 1 | y_1:T)
    g = [sum(v * end[k[-1]] for k, v in w.items() if k[-1] == x) / zend for x in range(L)]
    for x in range(L):
        c_end[x] += g[x]
        end[x] += rate(c_end[x]) * g[x] * (1 - end[x])
    ends = g
    final = LowParams(torch.tensor(init), torch.tensor(trans), torch.tensor(end), torch.tensor(c_init),
                      torch.tensor(c_trans), torch.tensor(c_end))
    return score, final, (torch.tensor(starts), torch.tensor(moves), torch.tensor(ends))


def stack(p: LowParams) -> LowParams:
    return LowParams(*(t.clone()[None] for t in (p.init, p.trans, p.end, p.init_count, p.trans_count,
                                                  p.end_count)))


@pytest.mark.parametrize("seed,eta", [(0, 1e-3), (1, 0.3), (2, 0.0)])
def test_em_pass_score_is_prequential_and_its_updates_are_the_rule(seed, eta):
    p, logb, _ = tiny_chain(seed)
    ref, final, _ = brute_force(p, logb, eta)
    q = stack(p)
    _, ll = em_pass(q, logb, EMSettings(eta=eta, schedule="adaptive"))
    assert float(ll[0]) == pytest.approx(ref, rel=1e-10)
    for got, want in zip((q.init, q.trans, q.end, q.init_count, q.trans_count, q.end_count),
                         (final.init, final.trans, final.end, final.init_count, final.trans_count, final.end_count)):
        assert torch.allclose(got[0], want.to(got), atol=1e-12)


def test_evidence_is_the_dirichlet_posterior_and_a_pass_adds_its_soft_counts():
    """From evidence_params(n), one pass (no η floor) ends at evidence_params(n + soft counts of the pass)."""
    p, logb, allowed = tiny_chain(4, T=6)
    L = logb.shape[1]
    g = torch.Generator().manual_seed(5)
    n_init = torch.rand(L, generator=g, dtype=torch.float64) * 2
    n_trans = torch.rand(L, L, generator=g, dtype=torch.float64) * 5 * allowed
    n_end = torch.rand(L, generator=g, dtype=torch.float64)
    ev = evidence_params(n_init[None], n_trans[None], n_end[None], allowed, 1.0, 0.05)
    # the posterior mean by hand
    row = n_trans.sum(-1)
    assert torch.allclose(ev.trans[0], (n_trans + allowed / allowed.sum(-1, keepdim=True)) / (row + 1)[:, None])
    assert torch.allclose(ev.init[0], (n_init + 1 / L) / (n_init.sum() + 1))
    assert torch.allclose(ev.end[0], (n_end + 0.05) / (row + n_end + 1))
    back = evidence_counts(ev, allowed, 1.0, 0.05)
    for a, b in zip(back, (n_init, n_trans, n_end)):
        assert torch.allclose(a[0], b, atol=1e-12)
    one = LowParams(*(t[0] for t in (ev.init, ev.trans, ev.end, ev.init_count, ev.trans_count, ev.end_count)))
    _, _, (starts, moves, ends) = brute_force(one, logb, 0.0)
    em_pass(ev, logb, EMSettings(eta=0.0))
    after = evidence_counts(ev, allowed, 1.0, 0.05)
    for a, b in zip(after, (n_init + starts, n_trans + moves, n_end + ends)):
        assert torch.allclose(a[0], b, atol=1e-10)


def test_evidence_follows_the_itm():
    g = torch.Generator().manual_seed(6)
    H, L = 2, 4
    t = {"evidence_init": torch.rand(H, L, generator=g), "evidence_trans": torch.rand(H, L, L, generator=g),
         "evidence_end": torch.rand(H, L, generator=g)}
    out = evidence_after_event(t, ItmEvent(ADD_NODE, L, -1))
    assert out["evidence_trans"].shape == (H, L + 1, L + 1) and out["evidence_init"].shape == (H, L + 1)
    assert torch.equal(out["evidence_trans"][:, :L, :L], t["evidence_trans"])
    assert float(out["evidence_trans"][:, L].abs().sum() + out["evidence_trans"][:, :, L].abs().sum()) == 0.0
    out = evidence_after_event(t, ItmEvent(REMOVE_EDGE, 1, 2))
    assert float(out["evidence_trans"][:, 1, 2].abs().sum() + out["evidence_trans"][:, 2, 1].abs().sum()) == 0.0
    keep = torch.ones(L, L, dtype=torch.bool)
    keep[1, 2] = keep[2, 1] = False
    assert torch.equal(out["evidence_trans"][:, keep], t["evidence_trans"][:, keep])
    out = evidence_after_event(t, ItmEvent(REMOVE_NODE, 1))
    rest = [0, 2, 3]
    assert torch.equal(out["evidence_trans"], t["evidence_trans"][:, rest][:, :, rest])
    assert torch.equal(out["evidence_end"], t["evidence_end"][:, rest])


def test_should_grow_prequential_is_the_sign_per_frame():
    assert should_grow("prequential", -100.0, -101.0, 50, 7, 0.25, 0.01) == (True, pytest.approx(1 / 50))
    assert should_grow("prequential", -101.0, -100.0, 50, 7, 0.25, 0.01) == (False, pytest.approx(-1 / 50))


def test_statistic_is_the_prequential_comparison_it_reports():
    """Recomputed outside the model: every XH's evidence and a fresh XH, one pass each over all L states."""
    demos, _ = standardised_demos(3, reps=6, seed=11, noise=0.1)
    model = GHDBN(3, growth="prequential", dtype=torch.float64, **NO_SCALING)
    checked = 0
    for _, d in demos:
        d = d.double()
        if model.num_high_states >= 2:
            probe = copy.deepcopy(model)
            z = probe.itm.update_many(d)
            if not z:  # no ITM event: the nodes are those the model scores with
                H, c0 = model.num_high_states, 1.0
                counts = [torch.cat([getattr(model, n), torch.zeros((1,) + getattr(model, n).shape[1:],
                                                                    dtype=torch.float64)]) for n in TRANSITION_EVIDENCE]
                cand = evidence_params(*counts, model.allowed, c0, 0.05)
                cov = model.scaled_covariances if hasattr(model, "scaled_covariances") else model.covariances
                from ghdbn_torch.inference.emission import GaussianEmission

                logb = GaussianEmission(model.itm.nodes, cov).log_prob(d)
                _, ll = em_pass(cand, logb, EMSettings(eta=0.0))
                r = model.learn(d)
                assert not r.nodes_added and not r.edges_added and not r.nodes_removed and not r.edges_removed
                want = float(ll[H] - ll[:H].max()) / len(d)
                assert r.statistic == pytest.approx(want, abs=1e-8)
                assert r.created == (want > 0)
                if not r.created:
                    assert r.high_state == int(ll[:H].argmax())
                checked += 1
                continue
        model.learn(d)
    assert checked >= 3


def learn(model: GHDBN, demos) -> list:
    return [model.learn(d) for d in demos]


@pytest.mark.parametrize("dim,seed", [(3, 0), (3, 1), (6, 2), (12, 3)])
def test_grows_on_each_new_action_and_never_on_a_repeat(dim, seed):
    demos, _ = standardised_demos(dim, reps=3, seed=seed)
    model = GHDBN(dim, growth="prequential", **NO_SCALING)
    reports = learn(model, [d for _, d in demos])
    kinds, seen = [k for k, _ in demos], set()
    for k, r in zip(kinds, reports):
        assert r.created == (k not in seen), (k, r.statistic)
        seen.add(k)
    xh = {k: r.high_state for k, r in zip(kinds, reports) if r.created}
    assert all(r.high_state == xh[k] for k, r in zip(kinds, reports)), "each repeat joins its own action's XH"
    assert model.num_high_states == 3


@pytest.mark.parametrize("length", [30, 60, 120, 360])
def test_the_decision_does_not_depend_on_the_demonstrations_length(length):
    """A repeat of a known action, and a new action, of any length: no threshold scales with T."""
    g = torch.Generator().manual_seed(21)
    base = [synthetic_action(k, g, dim=3, noise=0.1) for k in (0, 1, 0, 1)]
    x = torch.cat(base)
    mu, sd = x.mean(0), x.std(0)
    model = GHDBN(3, growth="prequential", **NO_SCALING)
    learn(model, [(d - mu) / sd for d in base])
    assert model.num_high_states == 2
    h = torch.Generator().manual_seed(22 + length)
    repeat = (synthetic_action(0, h, dim=3, noise=0.1, length=length) - mu) / sd
    new = (synthetic_action(2, h, dim=3, noise=0.1, length=length) - mu) / sd
    r = copy.deepcopy(model).learn(repeat)
    assert not r.created and r.high_state == 0
    r = copy.deepcopy(model).learn(new)
    assert r.created and r.high_state == 2


def test_evidence_counts_each_demonstration_once_and_merges_add_up(tmp_path):
    demos, _ = standardised_demos(3, reps=2, seed=5)
    model = GHDBN(3, growth="prequential", **NO_SCALING)
    reports = learn(model, [d for _, d in demos])
    starts = model.evidence_init.sum(-1)
    per_xh = torch.bincount(torch.tensor([r.high_state for r in reports]), minlength=model.num_high_states)
    removed = sum(r.nodes_removed for r in reports)
    if removed == 0:  # a removed node takes its counts with it
        assert torch.allclose(starts, per_xh.to(starts), atol=1e-4)
        assert torch.allclose(model.evidence_end.sum(-1), per_xh.to(starts), atol=1e-4)
    assert bool((model.evidence_trans[:, ~model.allowed] == 0).all())
    path = tmp_path / "m.safetensors"
    model.save(path)
    again = GHDBN.load(path)
    for name in EVIDENCE_BUFFERS:
        assert torch.equal(getattr(again, name), getattr(model, name))
    d = demos[0][1]
    assert again.learn(d).statistic == pytest.approx(model.learn(d).statistic, abs=1e-6)
    total = [getattr(model, n)[0] + getattr(model, n)[1] for n in EVIDENCE_BUFFERS]
    model.merge_high(0, 1)
    for n, t in zip(EVIDENCE_BUFFERS, total):
        assert torch.allclose(getattr(model, n)[0], t)
        assert getattr(model, n).shape[0] == model.num_high_states


def test_other_criteria_keep_evidence_shapes_in_step():
    demos, _ = standardised_demos(3, reps=1, seed=7)
    model = GHDBN(3, **NO_SCALING)  # the default criterion keeps no evidence, but its buffers follow H and L
    learn(model, [d for _, d in demos])
    H, L = model.num_high_states, model.num_low_states
    assert model.evidence_init.shape == (H, L) and model.evidence_trans.shape == (H, L, L)
    assert float(model.evidence_trans.abs().sum()) == 0.0


def test_all_paths_brute_force_is_itself_right_on_a_two_state_case():
    """The reference above, checked once by hand: two states, two frames, counts so large that the
    parameters never move, against the sum over the four paths of the model's own probabilities."""
    p = LowParams(torch.tensor([0.3, 0.7], dtype=torch.float64),
                  torch.tensor([[0.9, 0.1], [0.2, 0.8]], dtype=torch.float64),
                  torch.tensor([0.1, 0.4], dtype=torch.float64), torch.tensor(0.0, dtype=torch.float64),
                  torch.zeros(2, dtype=torch.float64), torch.zeros(2, dtype=torch.float64))
    b = torch.tensor([[0.5, 0.2], [0.1, 0.6]], dtype=torch.float64)
    big = LowParams(p.init, p.trans, p.end, torch.tensor(1e300, dtype=torch.float64),
                    torch.full((2,), 1e300, dtype=torch.float64), torch.full((2,), 1e300, dtype=torch.float64))
    score, _, _ = brute_force(big, b.log(), 0.0)
    total = 0.0
    for x1, x2 in itertools.product(range(2), repeat=2):
        total += (p.init[x1] * b[0, x1] * (1 - p.end[x1]) * p.trans[x1, x2] * b[1, x2] * p.end[x2]).item()
    assert score == pytest.approx(math.log(total), rel=1e-12)


def test_a_file_saved_without_evidence_loads_with_none(tmp_path):
    """Model files written before the evidence buffers existed load, with zero counts of the right shape."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    from ghdbn_torch.models import io

    demos, _ = standardised_demos(3, reps=1, seed=8)
    model = GHDBN(3, **NO_SCALING)
    learn(model, [d for _, d in demos])
    path = tmp_path / "m.safetensors"
    model.save(path)
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys() if k not in EVIDENCE_BUFFERS}
    meta.update(format_version="2", sha256=io._digest(tensors))  # a version 2 file, as written before the evidence
    old = tmp_path / "old.safetensors"
    save_file(tensors, str(old), metadata=meta)
    again = GHDBN.load(old)
    assert again.evidence_trans.shape == (model.num_high_states, model.num_low_states, model.num_low_states)
    assert float(again.evidence_trans.abs().sum()) == 0.0
    assert torch.equal(again.low_trans, model.low_trans)


def test_a_model_whose_cpts_were_set_by_hand_learns_and_saves(tmp_path):
    """CPTs written directly (as synthetic.random_ghdbn does) leave no evidence: it starts empty, of the right shape."""
    from ghdbn_torch.synthetic import random_ghdbn, smooth_demos

    model = random_ghdbn(3, 7, seed=1)
    model.config["growth"] = "prequential"
    model.save(tmp_path / "m.safetensors")
    assert GHDBN.load(tmp_path / "m.safetensors").evidence_init.shape == (3, 7)
    r = model.learn(smooth_demos(0, 1, 30, 0.05)[0])
    H, L = model.num_high_states, model.num_low_states
    assert model.evidence_trans.shape == (H, L, L)
    assert float(model.evidence_init[r.high_state].sum()) == pytest.approx(1.0, abs=1e-4)
