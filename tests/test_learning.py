"""Online learning: EM(η) against a known generating chain, CPT growth events, XH growth and merging."""
from __future__ import annotations

import pytest
import torch

from conftest import standardised_demos
from ghdbn_torch import GHDBN
from ghdbn_torch.inference.online_em import EMSettings, LowParams, covariance_pass, em_pass
from ghdbn_torch.models import cpt
from ghdbn_torch.models.growth import GROWTH_CRITERIA, chi2_quantile
from ghdbn_torch.models.itm import ADD_EDGE, ADD_NODE, REMOVE_NODE, ItmEvent
from ghdbn_torch.synthetic import synthetic_action

# ----------------------------------------------------------------------------- EM(η) on a known chain
L_TRUE = 4
PI = torch.tensor([0.7, 0.1, 0.1, 0.1], dtype=torch.float64)
A = torch.tensor([[0.8, 0.2, 0.0, 0.0],
                  [0.0, 0.7, 0.3, 0.0],
                  [0.0, 0.0, 0.75, 0.25],
                  [0.1, 0.0, 0.0, 0.9]], dtype=torch.float64)
END = torch.tensor([0.01, 0.01, 0.02, 0.08], dtype=torch.float64)
MEANS = torch.tensor([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]], dtype=torch.float64)


def sample_demo(g: torch.Generator):
    """A complete sequence of the known chain: (T, 2) observations with unit-variance noise."""
    states = [int(torch.multinomial(PI, 1, generator=g))]
    while float(torch.rand((), generator=g, dtype=torch.float64)) >= END[states[-1]] or len(states) < 2:
        states.append(int(torch.multinomial(A[states[-1]], 1, generator=g)))
    s = torch.tensor(states)
    return MEANS[s] + 0.7 * torch.randn(len(s), 2, generator=g, dtype=torch.float64)


def log_emission(y):
    mvn = torch.distributions.MultivariateNormal(MEANS, covariance_matrix=0.49 * torch.eye(2, dtype=torch.float64))
    return mvn.log_prob(y[:, None, :])


def fresh(m=1):
    allowed = (A > 0) | torch.eye(4, dtype=torch.bool)
    z = torch.zeros
    return LowParams(torch.full((m, 4), 0.25, dtype=torch.float64),
                     cpt.normalise(allowed.to(torch.float64)).expand(m, 4, 4).clone(),
                     torch.full((m, 4), 0.05, dtype=torch.float64), z(m, dtype=torch.float64),
                     z(m, 4, dtype=torch.float64), z(m, 4, dtype=torch.float64))


@pytest.mark.parametrize("schedule,voting", [("adaptive", False), ("fixed", False), ("adaptive", True)])
def test_em_rows_stay_normalised(schedule, voting):
    g = torch.Generator().manual_seed(0)
    p = fresh()
    s = EMSettings(eta=0.05, schedule=schedule, voting=voting)
    for _ in range(20):
        em_pass(p, log_emission(sample_demo(g)), s)
        assert torch.allclose(p.trans.sum(-1), torch.ones(1, 4, dtype=torch.float64), atol=1e-10)
        assert torch.allclose(p.init.sum(-1), torch.ones(1, dtype=torch.float64), atol=1e-10)
        assert bool((p.trans >= 0).all()) and bool((p.end >= 0).all()) and bool((p.end <= 1).all())
        assert bool((p.trans[0][A == 0] == 0).all()), "transitions off the allowed set stay impossible"


def test_em_error_to_the_generating_chain_shrinks_with_data():
    g = torch.Generator().manual_seed(1)
    p = fresh()
    s = EMSettings(eta=0.005, schedule="adaptive")
    errors = {}
    for n in range(1, 201):
        em_pass(p, log_emission(sample_demo(g)), s)
        if n in (5, 40, 200):
            errors[n] = (float((p.trans[0] - A).abs().max()), float((p.init[0] - PI).abs().max()))
    assert errors[40][0] < errors[5][0] and errors[200][0] < errors[40][0]
    assert errors[200][0] < 0.05 and errors[200][1] < 0.1
    assert errors[200][1] < errors[5][1]


def test_prequential_score_is_the_online_predictive_likelihood():
    """em_pass's score equals Σ_t log p(y_t | y_<t) computed by hand with the evolving parameters."""
    g = torch.Generator().manual_seed(2)
    y = sample_demo(g)[:12]
    logb = log_emission(y)
    p = fresh()
    _, ll = em_pass(p, logb, EMSettings(schedule="fixed", eta=0.0))  # η = 0: parameters never move
    q = fresh()
    alpha = q.init[0] * logb[0].exp()
    ref = torch.log(alpha.sum())
    alpha = alpha / alpha.sum()
    for t in range(1, len(y)):
        pred = (alpha * (1 - q.end[0])) @ q.trans[0]
        joint = pred * logb[t].exp()
        ref = ref + torch.log(joint.sum())
        alpha = joint / joint.sum()
    ref = ref + torch.log((alpha * q.end[0]).sum())
    assert float(ll[0]) == pytest.approx(float(ref), rel=1e-10)


def test_covariance_pass_closed_form_equals_the_sequential_rule():
    g = torch.Generator().manual_seed(3)
    T, L, D = 25, 3, 2
    y = torch.randn(T, D, generator=g, dtype=torch.float64)
    w = torch.softmax(torch.randn(T, L, generator=g, dtype=torch.float64), -1)
    means = torch.randn(L, D, generator=g, dtype=torch.float64)
    for schedule in ("adaptive", "fixed"):
        s = EMSettings(eta=0.1, schedule=schedule, min_variance=0.01)
        cov = torch.eye(D, dtype=torch.float64).expand(L, D, D).clone()
        cnt = torch.tensor([0.0, 2.0, 5.0], dtype=torch.float64)
        ref_cov, ref_cnt = cov.clone(), cnt.clone()
        for t in range(T):  # the rule as written, one frame at a time
            ref_cnt += w[t]
            r = torch.clamp(1 / (ref_cnt + 1), min=0.1) if schedule == "adaptive" else torch.full((L,), 0.1)
            d = y[t] - means
            target = d[:, :, None] * d[:, None, :] + 0.01 * torch.eye(D, dtype=torch.float64)
            ref_cov += (r * w[t])[:, None, None] * (target - ref_cov)
        covariance_pass(y, w, means, cov, cnt, s)
        assert torch.allclose(cov, ref_cov, atol=1e-12) and torch.allclose(cnt, ref_cnt)
        assert bool((torch.linalg.eigvalsh(cov) >= 0.01 - 1e-12).all())


# ----------------------------------------------------------------------------- growth events
def test_growth_events_keep_untouched_values():
    g = torch.Generator().manual_seed(4)
    H, L, D = 2, 5, 3
    allowed = torch.rand(L, L, generator=g) > 0.4
    allowed = allowed | allowed.T | torch.eye(L, dtype=torch.bool)
    tables = {
        "low_init": cpt.normalise(torch.rand(H, L, generator=g)),
        "low_trans": cpt.normalise(torch.rand(H, L, L, generator=g) * allowed),
        "end_low": torch.rand(H, L, generator=g) * 0.5,
        "low_init_count": torch.ones(H),
        "low_trans_count": torch.ones(H, L),
        "end_low_count": torch.ones(H, L),
        "covariances": torch.eye(D).expand(L, D, D).clone(),
        "cov_count": torch.ones(L),
    }
    out = cpt.apply_event(tables, ItmEvent(ADD_NODE, L, -1), new_edge_prob=0.1, end_init=0.05, cov_init=torch.eye(D))
    assert out["low_trans"].shape == (H, L + 1, L + 1)
    assert torch.equal(out["low_trans"][:, :L, :L], tables["low_trans"]), "old rows untouched"
    assert torch.equal(out["end_low"][:, :L], tables["end_low"])
    out2 = cpt.apply_event(out, ItmEvent(ADD_EDGE, 1, L), new_edge_prob=0.1, end_init=0.05, cov_init=torch.eye(D))
    rows = [i for i in range(L) if i != 1]
    assert torch.equal(out2["low_trans"][:, rows, :L], tables["low_trans"][:, rows]), "rows not on the edge untouched"
    assert torch.allclose(out2["low_trans"].sum(-1), torch.ones(H, L + 1))
    out3 = cpt.apply_event(out2, ItmEvent(REMOVE_NODE, 3), new_edge_prob=0.1, end_init=0.05, cov_init=torch.eye(D))
    assert out3["low_trans"].shape == (H, L, L) and out3["covariances"].shape == (L, D, D)
    assert torch.allclose(out3["low_trans"].sum(-1), torch.ones(H, L))


# ----------------------------------------------------------------------------- XH growth and merging
@pytest.mark.parametrize("dim", [2, 3, 6, 12])
def test_three_actions_give_three_states_and_repeats_none(dim):
    demos, _ = standardised_demos(dim, reps=4, seed=1)
    model = GHDBN(dim)
    assigned = {}
    for k, d in demos:
        r = model.learn(d)
        assigned.setdefault(k, set()).add(r.high_state)
        assert torch.allclose(model.low_trans.sum(-1), torch.ones_like(model.low_trans.sum(-1)), atol=1e-5)
    assert model.num_high_states == 3
    assert all(len(v) == 1 for v in assigned.values()), f"each action keeps one state: {assigned}"
    assert len(set.union(*assigned.values())) == 3, "the three actions got three different states"


def test_report_says_what_grew(learned3):
    _, _, reports, _ = learned3
    assert reports[0].created and reports[0].nodes_added >= 2 and reports[0].edges_added >= 1
    assert [r.created for r in reports].count(True) == 3
    for r in reports[1:]:
        assert len(r.scores) == r.num_high_states - int(r.created) or r.merged
        assert r.frames > 0 and r.num_low_states >= 2
    repeat = reports[3]  # the second demonstration of action 0
    assert not repeat.created
    # an EM(η) step does not lower the demonstration's likelihood, once the floor that smooths the
    # rows (prob_floor, 0.1 by default, a regulariser that may cost likelihood) is out of the way
    demos, _ = standardised_demos(3, 3, seed=0)
    sharp = GHDBN(3, dtype=torch.float64, prob_floor=1e-6)
    again = [sharp.learn(d) for _, d in demos][3]
    assert not again.created and again.log_likelihood_after >= again.log_likelihood_before


def test_duplicate_states_merge():
    demos, _ = standardised_demos(3, reps=3, seed=2)
    model = GHDBN(3, growth="adapt", growth_threshold=-1e9, merge_threshold=None)  # force a new XH for every demo
    for _, d in demos[:6]:
        model.learn(d)
    assert model.num_high_states == 6
    action_of = [k for k, _ in demos[:6]]  # which action each current state was made from
    model.config["growth_threshold"] = 0.3  # the defaults again, merging on
    model.config["merge_threshold"] = 0.1
    model.config["merge_max_gain"] = 0.15
    merges = 0
    for k, d in demos[6:]:
        r = model.learn(d)
        assert not r.created
        for keep, drop in r.merged:  # indices as they were before this demonstration's merges
            assert action_of[keep] == action_of[drop] == k, "only states of the demonstrated action merge"
        drops = {drop for _, drop in r.merged}
        action_of = [a for i, a in enumerate(action_of) if i not in drops]
        merges += len(drops)
    assert merges >= 1 and model.num_high_states == 6 - merges
    assert torch.allclose(model.high_init.sum(), torch.tensor(1.0))


def test_merge_high_keeps_a_valid_model(learned3):
    model = GHDBN(3, dtype=torch.float64)
    model.load_state_dict(learned3[0].state_dict())
    model.merge_high(0, 2)
    assert model.num_high_states == 2
    for t in (model.high_init, model.low_init, model.low_trans, model.high_trans):
        assert torch.allclose(t.sum(-1), torch.ones_like(t.sum(-1)))
    with pytest.raises(ValueError, match="two different states"):
        model.merge_high(1, 1)


# Each criterion (and Voting-EM) on a case where it must grow and on one where it must not. The model
# first knows K synthetic actions (assigned by hand, so every setting starts from the same place); then
# either a demonstration of an action it has never seen arrives (must grow), or a second draw of a known
# action from the same generator (must not grow: a real repeat, new noise, warp and length).
GROWTH_SETTINGS = [(c, False) for c in GROWTH_CRITERIA] + [("adapt", True)]
GROWTH_SEEDS = range(5)
# (criterion, voting, case, K) that fail with the default settings, measured (see each reason)
GROWTH_FAILS = {
    ("bic", False, "grow", 1): "BIC does not grow on a second action on any of seeds 0-4: gain 56-78 nats against "
                               "k/2 log T with k = 33-47 free parameters, statistic -7.9 to -43.2",
    ("bic", False, "grow", 2): "BIC does not grow on a third action on any of seeds 0-4: gain 34-56 nats, k = 47-57, "
                               "statistic -58.0 to -78.8",
    ("chi2", False, "grow", 2): "chi2 misses the third action on seeds 1 and 3: 2 x gain = 67.8 and 82.0 against the "
                                "chi2_k 0.99-quantiles 72.4 (k = 47) and 84.7 (k = 57)",
}


def _growth_case(seed: int, known: int):
    """K = ``known`` learned actions, a new one, and a repeat of each known one, standardised together."""
    g = torch.Generator().manual_seed(seed)
    train = [synthetic_action(k, g) for k in range(known)]
    new = synthetic_action(known, g)
    repeats = [synthetic_action(k, g) for k in range(known)]
    pooled = torch.cat(train + [new] + repeats)
    mu, sd = pooled.mean(0), pooled.std(0)
    z = lambda d: (d - mu) / sd  # noqa: E731
    return [z(d) for d in train], z(new), [z(d) for d in repeats]


def _growth_params():
    out = []
    for criterion, voting in GROWTH_SETTINGS:
        for case in ("grow", "repeat"):
            for known in (1, 2):
                reason = GROWTH_FAILS.get((criterion, voting, case, known))
                marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
                name = f"{criterion}{'-voting' if voting else ''}-{case}-K{known}"
                out.append(pytest.param(criterion, voting, case, known, marks=marks, id=name))
    return out


@pytest.mark.parametrize("criterion,voting,case,known", _growth_params())
def test_growth_criterion_grows_on_a_new_action_and_not_on_a_repeat(criterion, voting, case, known):
    stats = []
    for seed in GROWTH_SEEDS:
        train, new, repeats = _growth_case(seed, known)
        model = GHDBN(3, growth=criterion, voting=voting)
        for k, d in enumerate(train):
            assert model.learn(d, high_state=k).high_state == k
        state = model.state_dict()
        if case == "grow":
            r = model.learn(new)
            stats.append(round(r.statistic, 3))
            assert r.created and r.high_state == known and model.num_high_states == known + 1, \
                f"seed {seed}: a new action did not grow an XH; statistics so far {stats}"
        else:
            for k, d in enumerate(repeats):
                assert d.shape != train[k].shape or not torch.equal(d, train[k]), "a repeat is a new draw"
                m = GHDBN(3, growth=criterion, voting=voting)
                for j, t in enumerate(train):
                    m.learn(t, high_state=j)
                assert all(torch.equal(v, m.state_dict()[n]) for n, v in state.items())
                r = m.learn(d)
                stats.append(round(r.statistic, 3))
                assert not r.created and r.high_state == k and m.num_high_states == known, \
                    f"seed {seed}: a repeat of action {k} grew or went elsewhere; statistics so far {stats}"


def test_chi2_quantile_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    for q in (0.5, 0.95, 0.99):
        for df in (1, 3, 10, 57.5, 400):
            assert chi2_quantile(q, df) == pytest.approx(float(stats.chi2.ppf(q, df)), rel=1e-7)


def test_learning_is_deterministic():
    demos, _ = standardised_demos(3, reps=1, seed=4)
    a, b = GHDBN(3), GHDBN(3)
    for _, d in demos:
        a.learn(d)
        b.learn(d)
    for (k, va), (_, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(va, vb), k


def test_fixed_covariance_stays_at_the_initial_variance():
    demos, _ = standardised_demos(3, reps=1, seed=5)
    m = GHDBN(3, covariance="fixed", eta_schedule="fixed", eta=0.1)
    for _, d in demos:
        m.learn(d)
    fixed = m.config["init_variance"] * torch.eye(3)  # in the model's standardised units
    assert torch.allclose(m.scaled_covariances, fixed.expand_as(m.scaled_covariances))
    learned = GHDBN(3, eta_schedule="fixed", eta=0.1)
    for _, d in demos:
        learned.learn(d)
    assert not torch.allclose(learned.scaled_covariances, fixed), \
        "learned covariances move (so the check above is not vacuous)"


def test_particle_inference_in_learn_tracks_exact_learning():
    """learn(inference="particle") grows the same structure and nearly the same tables as exact EM."""
    demos, _ = standardised_demos(3, reps=2, seed=6)
    exact = GHDBN(3, dtype=torch.float64)
    smc = GHDBN(3, dtype=torch.float64, inference="particle", num_particles=2000)
    g = torch.Generator().manual_seed(0)
    for _, d in demos:
        a, b = exact.learn(d), smc.learn(d, generator=g)
        assert a.high_state == b.high_state and a.created == b.created
    assert exact.num_high_states == smc.num_high_states
    # rows the data reached agree (rows with almost no posterior mass are left to chance)
    diff = (exact.low_trans - smc.low_trans).abs().max(-1).values
    seen = exact.low_trans_count > 5
    assert float(diff[seen].max()) < 0.1
    assert float((diff * exact.low_trans_count).sum() / exact.low_trans_count.sum()) < 0.02
    again = GHDBN(3, dtype=torch.float64, inference="particle", num_particles=2000)
    g = torch.Generator().manual_seed(0)
    for _, d in demos:
        again.learn(d, generator=g)
    assert torch.equal(again.low_trans, smc.low_trans), "same seed, same result"


def brute_force_em(init, trans, end, counts, logb, eta, schedule, prior_count=1.0):
    """EM(η) over one complete demonstration as the rule is written (:mod:`ghdbn_torch.inference.online_em`),
    each filtered two-slice posterior P(XL_t-1, XL_t | y_1:t) summed over every XL path of the prefix,
    each path weighted with the CPTs as they stood when each of its frames arrived."""
    init, trans, end = init.clone(), trans.clone(), end.clone()
    ic, tc, ec = (c.clone() for c in counts)
    T, L = logb.shape
    b = logb.exp()

    def rate(c):
        return torch.full_like(c, eta) if schedule == "fixed" else torch.clamp(1.0 / (c + prior_count), min=eta)

    pi0 = init.clone()
    w = pi0 * b[0]
    w = w / w.sum()
    ic = ic + 1.0
    init = init + rate(ic) * (w - init)
    last, stood = w, []  # stood[s - 1]: (A, e) when frame s arrived
    for t in range(1, T):
        stood.append((trans.clone(), end.clone()))
        paths = torch.cartesian_prod(*[torch.arange(L)] * (t + 1)).reshape(-1, t + 1)
        weight = pi0[paths[:, 0]] * b[0, paths[:, 0]]
        for s in range(1, t + 1):
            A, e = stood[s - 1]
            prev, cur = paths[:, s - 1], paths[:, s]
            weight = weight * (1 - e[prev]) * A[prev, cur] * b[s, cur]
        xi = torch.zeros(L, L, dtype=logb.dtype).index_put_((paths[:, t - 1], paths[:, t]), weight, accumulate=True)
        xi = xi / xi.sum()
        gamma = xi.sum(1)
        tc, ec = tc + gamma, ec + gamma
        ra, re = rate(tc), rate(ec)
        trans = trans * (1 - ra * gamma)[:, None] + ra[:, None] * xi
        end = end * (1 - re * gamma)
        last = xi.sum(0)
    g = last * end  # EL_T = 1
    g = g / g.sum()
    ec = ec + g
    end = end + rate(ec) * g * (1 - end)
    return init, trans, end, (ic, tc, ec)


@pytest.mark.parametrize("inference", ["rbpf", "exact"])
@pytest.mark.parametrize("schedule", ["adaptive", "fixed"])
def test_learning_with_xh_known_equals_brute_force_enumeration(inference, schedule):
    """learn(inference="rbpf") (and the exact pass) against EM(η) computed from enumerated XL paths.

    With the XH of a demonstration fixed, the Rao-Blackwellised filter integrates the low level exactly;
    the reference here sums over every XL path of a 7-frame demonstration of a 5-state model instead
    of running any forward recursion, and applies the EM(η) rule and the floors as written.
    """
    g = torch.Generator().manual_seed(0)
    kw = dict(e_max=1.0, dtype=torch.float64, inference=inference, eta=0.2, eta_schedule=schedule,
              prob_floor=1e-3, end_floor=1e-3)
    model = GHDBN(2, **kw)
    for _ in range(2):
        model.learn(synthetic_action(2, g, dim=2, length=40, dtype=torch.float64), high_state=0)
    L = model.num_low_states
    assert 4 <= L <= 6, L
    y = synthetic_action(2, g, dim=2, length=42, dtype=torch.float64)[::6]  # (7, 2)
    mvn = torch.distributions.MultivariateNormal(model.means, covariance_matrix=model.covariances)
    logb = mvn.log_prob(y[:, None, :])  # (T, L), from the node Gaussians directly
    before = (model.low_init[0], model.low_trans[0], model.end_low[0],
              (model.low_init_count[0], model.low_trans_count[0], model.end_low_count[0]))
    allowed = model.allowed.to(torch.float64)
    r = model.learn(y, high_state=0)
    assert (r.nodes_added, r.nodes_removed, r.edges_added, r.edges_removed) == (0, 0, 0, 0), "the ITM stays put"
    init, trans, end, (ic, tc, ec) = brute_force_em(*before, logb, 0.2, schedule)
    fl, ef = 1e-3, 1e-3  # the floors: allowed entries >= prob_floor, renormalised; e in [end_floor, 1 - end_floor]
    trans = torch.clamp(trans, min=fl) * allowed
    trans = trans / trans.sum(-1, keepdim=True)
    init = torch.clamp(init, min=fl)
    init = init / init.sum()
    end = torch.clamp(end, ef, 1 - ef)
    torch.testing.assert_close(model.low_init[0], init, atol=1e-10, rtol=1e-8)
    torch.testing.assert_close(model.low_trans[0], trans, atol=1e-10, rtol=1e-8)
    torch.testing.assert_close(model.end_low[0], end, atol=1e-10, rtol=1e-8)
    torch.testing.assert_close(model.low_trans_count[0], tc, atol=1e-10, rtol=1e-8)
    torch.testing.assert_close(model.end_low_count[0], ec, atol=1e-10, rtol=1e-8)
    assert float(model.low_init_count[0]) == pytest.approx(float(ic))
    assert float((model.low_trans[0] - before[1]).abs().max()) > 1e-3, "the demonstration moved the rows"


# ----------------------------------------------------------------------------- assignment by hand
def test_hand_assignment_equals_the_tests_own_decisions():
    """Forcing each demonstration where the growth test sent it reproduces the model exactly."""
    demos, _ = standardised_demos(3, reps=3, seed=2)
    free = GHDBN(3, merge_threshold=None, dtype=torch.float64)
    decisions = [free.learn(d).high_state for _, d in demos]
    forced = GHDBN(3, merge_threshold=None, dtype=torch.float64)
    for (_, d), h in zip(demos, decisions):
        r = forced.learn(d, high_state=h)
        assert r.high_state == h
    a, b = free.state_dict(), forced.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_hand_assignment_overrides_the_test():
    demos, _ = standardised_demos(3, reps=2, seed=2)  # actions 0, 1, 2, 0, 1, 2
    model = GHDBN(3)
    for k, d in demos:
        if k < 2:
            r = model.learn(d, high_state=k if k < model.num_high_states else model.num_high_states)
            assert r.high_state == k and not r.merged
    assert model.num_high_states == 2
    # a new action forced into an existing state: the test would grow, the state learns it instead
    r = model.learn(demos[2][1], high_state=0)
    assert r.statistic > model.config["growth_threshold"], "the test would have grown"
    assert not r.created and r.high_state == 0 and model.num_high_states == 2
    r = model.learn(demos[0][1], high_state=2)  # a repeat given its own new state
    assert r.created and r.high_state == 2 and model.num_high_states == 3


@pytest.mark.parametrize("bad", [-1, 4, 1.0, True, "0"])
def test_bad_hand_assignment_is_refused_and_leaves_the_model(bad):
    demos, _ = standardised_demos(3, reps=1, seed=2)
    model = GHDBN(3)
    for _, d in demos:
        model.learn(d)
    assert model.num_high_states == 3
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(ValueError, match="high_state must be None or an int in"):
        model.learn(demos[0][1], high_state=bad)
    after = model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
