"""Exact filtering and smoothing against independent references: brute-force enumeration and hmmlearn."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.exact import forward_filter, smooth
from ghdbn_torch.models import cpt
from ghdbn_torch.synthetic import synthetic_action, synthetic_activity


def randomise(model: GHDBN, seed: int) -> GHDBN:
    """Random valid CPTs on the model's current structure (entries only where allowed)."""
    g = torch.Generator().manual_seed(seed)
    H, L = model.num_high_states, model.num_low_states
    dt = model.low_init.dtype
    r = lambda *s: torch.rand(*s, generator=g, dtype=dt) + 0.05  # noqa: E731
    model.high_init = cpt.normalise(r(H))
    model.high_trans = cpt.normalise(r(H, H))
    model.end_high = r(H).clamp(max=0.95)
    model.low_init = cpt.normalise(r(H, L))
    model.low_trans = cpt.normalise(r(H, L, L) * model.allowed.to(dt))
    model.end_low = r(H, L).clamp(max=0.9)
    return model


@pytest.fixture(scope="module")
def tiny():
    """H = 2, L = 3, D = 2, float64, random CPTs."""
    g = torch.Generator().manual_seed(5)
    model = GHDBN(2, max_nodes=3, dtype=torch.float64, growth_threshold=-1e9)  # every demo a new XH
    for k in (0, 1):
        model.learn(synthetic_action(k, g, dim=2, length=30, dtype=torch.float64))
    assert model.num_high_states == 2 and model.num_low_states == 3
    return randomise(model, 0)


def brute_force_filter(model: GHDBN, y: torch.Tensor):
    """P(XH_t | y_1:t) and log p(y) by summing the DBN's factorisation over every (XH, XL, EL) path."""
    H, L = model.num_high_states, model.num_low_states
    T = y.shape[0]
    mvn = torch.distributions.MultivariateNormal(model.means, covariance_matrix=model.covariances)
    like = torch.exp(mvn.log_prob(y[:, None, :]))  # (T, L)
    B = model.high_step
    post = torch.zeros(T, H, dtype=y.dtype)
    total = None
    for t in range(1, T + 1):
        acc = torch.zeros(H, dtype=y.dtype)
        for path in itertools.product(range(H), range(L), range(2), repeat=t):
            steps = [path[3 * i:3 * i + 3] for i in range(t)]
            h, x_l, el = steps[0]
            p = model.high_init[h] * model.low_init[h, x_l] * like[0, x_l]
            for i in range(1, t):
                h2, l2, el2 = steps[i]
                e = model.end_low[h, x_l]
                if el == 0:
                    p = p * (1 - e) * (h2 == h) * model.low_trans[h, x_l, l2]
                else:
                    p = p * e * B[h, h2] * model.low_init[h2, l2]
                p = p * like[i, l2]
                h, x_l, el = h2, l2, el2
            if el == 1:  # the prefix's last EL is summed out (its factors add to one): count one copy
                continue
            acc[h] += p
        post[t - 1] = acc / acc.sum()
        total = acc.sum()
    return post, torch.log(total)


def test_filter_equals_brute_force(tiny):
    g = torch.Generator().manual_seed(1)
    y = synthetic_action(0, g, dim=2, length=4, dtype=torch.float64)
    post, ll = brute_force_filter(tiny, y)
    assert torch.allclose(tiny.filter(y), post, atol=1e-10)
    assert torch.allclose(tiny.log_likelihood(y), ll, rtol=1e-10)


@pytest.mark.parametrize("mode", ["sparse", "dense"])
def test_kernel_modes_agree(tiny, mode):
    from ghdbn_torch.inference.exact import forward_filter

    g = torch.Generator().manual_seed(2)
    y = synthetic_activity([0, 1, 0], g, dim=2, length=20, dtype=torch.float64)[0][None]
    post, ll, _ = forward_filter(tiny.kernel(mode), tiny.emission(), y, None)
    assert torch.allclose(post[0], tiny.filter(y[0]), atol=1e-10)
    assert torch.allclose(ll[0], tiny.log_likelihood(y[0]), rtol=1e-10)


def hmmlearn_hmm(flat):
    """hmmlearn's GaussianHMM holding the flattened model's parameters (no fitting)."""
    return flat.to_hmmlearn()


def hmmlearn_score(flat, x: np.ndarray) -> float:
    return float(hmmlearn_hmm(flat).score(x))


def test_flatten_matches_hmmlearn_on_grown_model(learned3):
    model, _, _, (mu, sd) = learned3
    flat = model.flatten()
    H, L = model.num_high_states, model.num_low_states
    K = H * L
    assert flat.log_trans.shape == (K, K)
    assert torch.allclose(flat.log_trans.exp().sum(-1), torch.ones(K, dtype=torch.float64), atol=1e-12)
    assert torch.equal(flat.high_of, torch.arange(K) // L)
    g = torch.Generator().manual_seed(3)
    for kinds in ([0, 1], [2, 0, 1]):
        x = (synthetic_activity(kinds, g, dim=3, dtype=torch.float64)[0] - mu) / sd
        ours = float(model.log_likelihood(x))
        ref = hmmlearn_score(flat, x.numpy())
        assert ours == pytest.approx(ref, rel=1e-6)


def test_flatten_matches_hmmlearn_after_more_growth(learned3):
    """A model grown further (new nodes, edges, a removal) still flattens exactly."""
    model, demos, _, (mu, sd) = learned3
    grown = GHDBN(3, dtype=torch.float64, itm_epsilon=0.2)
    g = torch.Generator().manual_seed(9)
    for k in (0, 1, 2, 0, 2):
        grown.learn((synthetic_action(k, g, dim=3, noise=0.3, dtype=torch.float64) - mu) / sd)
    x = (synthetic_activity([1, 2], g, dim=3, dtype=torch.float64)[0] - mu) / sd
    assert float(grown.log_likelihood(x)) == pytest.approx(hmmlearn_score(grown.flatten(), x.numpy()), rel=1e-6)


@pytest.mark.parametrize("batch_shape", [(1,), (5,)])
def test_batch_lengths_and_streaming(learned3, batch_shape):
    model, _, _, (mu, sd) = learned3
    g = torch.Generator().manual_seed(4)
    B = batch_shape[0]
    seqs = [(synthetic_activity([i % 3, (i + 1) % 3], g, dim=3, dtype=torch.float64)[0] - mu) / sd for i in range(B)]
    T = max(len(s) for s in seqs)
    x = torch.zeros(B, T, 3, dtype=torch.float64)
    for i, s in enumerate(seqs):
        x[i, : len(s)] = s
    lengths = torch.tensor([len(s) for s in seqs])
    post = model.filter(x, lengths=lengths)
    ll = model.log_likelihood(x, lengths=lengths)
    for i, s in enumerate(seqs):
        assert torch.allclose(post[i, : len(s)], model.filter(s), atol=1e-10)
        assert bool((post[i, len(s):] == 0).all())
        assert torch.allclose(ll[i], model.log_likelihood(s), rtol=1e-10)
    # the streaming form gives the same posteriors frame by frame
    f = model.stream()
    s = seqs[0]
    rows = torch.stack([f.step(s[t]) for t in range(len(s))])
    assert torch.allclose(rows, model.filter(s), atol=1e-10)
    assert torch.allclose(f.log_likelihood, model.log_likelihood(s), rtol=1e-10)


def test_far_outlier_does_not_give_nan(learned3):
    model = learned3[0]
    x = torch.zeros(10, 3, dtype=torch.float64)
    x[5] = 60.0  # every node's Gaussian underflows here
    post = model.filter(x)
    assert bool(torch.isfinite(post).all())
    assert torch.allclose(post.sum(-1), torch.ones(10, dtype=torch.float64))
    assert bool(torch.isfinite(model.log_likelihood(x)))


def test_to_float32_and_state_dict(learned3):
    model = learned3[0]
    m32 = GHDBN(3)
    m32.load_state_dict(model.state_dict())
    assert m32.num_high_states == model.num_high_states
    x = torch.randn(30, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(m32.filter(x.float()).double(), model.filter(x), atol=1e-4)
    assert m32.filter(x).dtype == torch.float32  # inputs follow the model's dtype


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu(learned3):
    model = learned3[0]
    gpu = GHDBN(3, dtype=torch.float64)
    gpu.load_state_dict(model.state_dict())
    gpu = gpu.to("cuda")
    x = torch.randn(4, 40, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    p = gpu.filter(x.cuda())
    assert p.device.type == "cuda"
    assert torch.allclose(p.cpu(), model.filter(x), atol=1e-8)
    for lag in (None, 3):
        assert torch.allclose(gpu.smooth(x.cuda(), lag=lag).cpu(), model.smooth(x, lag=lag), atol=1e-8)


# -- smoothing: forward-backward and fixed lag ----------------------------------------------


def brute_force_smooth(model, y: torch.Tensor) -> torch.Tensor:
    """P(XH_t | y_1:T) by summing the DBN's factorisation over every (XH, XL) path and the EL of
    frames 1..T-1 (the last frame's EL sums out)."""
    H, L = model.num_high_states, model.num_low_states
    T = y.shape[0]
    mvn = torch.distributions.MultivariateNormal(model.means, covariance_matrix=model.covariances)
    like = torch.exp(mvn.log_prob(y[:, None, :]))
    acc = torch.zeros(T, H, dtype=y.dtype)
    for hl in itertools.product(range(H * L), repeat=T):
        for ends in itertools.product(range(2), repeat=T - 1):
            h, l_ = divmod(hl[0], L)
            p = model.high_init[h] * model.low_init[h, l_] * like[0, l_]
            for i in range(1, T):
                h2, l2 = divmod(hl[i], L)
                e = model.end_low[h, l_]
                if ends[i - 1] == 0:
                    p = p * (1 - e) * (h2 == h) * model.low_trans[h, l_, l2]
                else:
                    p = p * e * model.high_step[h, h2] * model.low_init[h2, l2]
                p = p * like[i, l2]
                h, l_ = h2, l2
            if p == 0:
                continue
            for i in range(T):
                acc[i, hl[i] // L] += p
    return acc / acc.sum(1, keepdim=True)


def test_smoothing_equals_brute_force(tiny):
    g = torch.Generator().manual_seed(1)
    y = synthetic_action(0, g, dim=2, length=4, dtype=torch.float64)
    ref = brute_force_smooth(tiny, y)
    assert torch.allclose(tiny.smooth(y), ref, atol=1e-10)
    # the fixed lag at time t is the full smoothing of the prefix y_1:t+lag
    for lag in (1, 2):
        fl = tiny.smooth(y, lag=lag)
        for t in range(4):
            prefix = y[: min(t + lag, 3) + 1]
            assert torch.allclose(fl[t], brute_force_smooth(tiny, prefix)[t], atol=1e-10)


def test_lag_zero_is_the_filter_and_long_lag_is_the_smoother(learned3):
    model, _, _, (mu, sd) = learned3
    g = torch.Generator().manual_seed(5)
    x = (synthetic_activity([0, 2, 1], g, dim=3, dtype=torch.float64)[0] - mu) / sd
    assert torch.allclose(model.smooth(x, lag=0), model.filter(x), atol=1e-10)
    full = model.smooth(x)
    assert torch.allclose(model.smooth(x, lag=len(x) - 1), full, atol=1e-10)
    assert torch.allclose(model.smooth(x, lag=10 * len(x)), full, atol=1e-10)
    assert torch.allclose(full.sum(-1), torch.ones(len(x), dtype=torch.float64), atol=1e-10)


def test_smoothing_matches_hmmlearn_posteriors(learned3):
    """hmmlearn's forward-backward on the flattened model, summed over XL per XH."""
    model, _, _, (mu, sd) = learned3
    flat = model.flatten()
    g = torch.Generator().manual_seed(6)
    x = (synthetic_activity([1, 0, 2], g, dim=3, dtype=torch.float64)[0] - mu) / sd
    ref = hmmlearn_hmm(flat).predict_proba(x.numpy())  # (T, K)
    per_high = np.zeros((len(x), model.num_high_states))
    np.add.at(per_high.T, flat.high_of.numpy(), ref.T)
    assert np.allclose(model.smooth(x).numpy(), per_high, atol=1e-6)


@pytest.mark.parametrize("lag", [None, 3])
@pytest.mark.parametrize("mode", ["sparse", "dense"])
def test_batch_lengths_and_modes(learned3, lag, mode):
    model, _, _, (mu, sd) = learned3
    g = torch.Generator().manual_seed(7)
    seqs = [(synthetic_activity([i % 3, (i + 2) % 3], g, dim=3, dtype=torch.float64)[0] - mu) / sd for i in range(3)]
    T = max(len(s) for s in seqs)
    x = torch.zeros(3, T, 3, dtype=torch.float64)
    for i, s in enumerate(seqs):
        x[i, : len(s)] = s
    lengths = torch.tensor([len(s) for s in seqs])
    post = smooth(model.kernel(mode), model.emission(), x, lengths, lag=lag)
    for i, s in enumerate(seqs):
        assert torch.allclose(post[i, : len(s)], model.smooth(s, lag=lag), atol=1e-10)
        assert bool((post[i, len(s):] == 0).all())


def test_bad_lag_is_refused(learned3):
    model = learned3[0]
    x = torch.zeros(5, 3, dtype=torch.float64)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(ValueError, match="lag must be None or an int >= 0"):
            model.smooth(x, lag=bad)
    with pytest.raises(ValueError):
        model.smooth(torch.zeros(5, 2, dtype=torch.float64))
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())


@pytest.mark.parametrize("lag", [0, 1, 4])
@pytest.mark.parametrize("batch", [None, 3])
def test_fixed_lag_stream_equals_batch_smoothing(learned3, lag, batch):
    model, _, _, (mu, sd) = learned3
    g = torch.Generator().manual_seed(8)
    x = (synthetic_activity([2, 0, 1], g, dim=3, dtype=torch.float64)[0] - mu) / sd
    x = x if batch is None else torch.stack([x, x.flip(0), x.roll(7, 0)])
    ref = model.smooth(x, lag=lag)  # (T, H) or (B, T, H)
    ref = ref if batch is None else ref.transpose(0, 1)  # frames first, like the stream
    f = model.stream(batch, lag=lag)
    out = [f.step(x[t] if batch is None else x[:, t]) for t in range(x.shape[-2])]
    assert all(o is None for o in out[:lag]) and all(o is not None for o in out[lag:])
    rows = torch.cat([torch.stack(out[lag:]), f.flush()])
    assert torch.allclose(rows, ref, atol=1e-10)
    assert torch.allclose(f.log_likelihood, model.log_likelihood(x), rtol=1e-10)
    assert f.flush().shape[0] == 0


def test_fixed_lag_stream_refuses_bad_settings(learned3):
    model = learned3[0]
    for bad in (-1, 2.0, True):
        with pytest.raises(ValueError, match="lag must be None or an int >= 0"):
            model.stream(lag=bad)
    with pytest.raises(ValueError, match="needs method='exact'"):
        model.stream(lag=2, method="particle")
    with pytest.raises(ValueError, match="frame must have shape"):
        model.stream(lag=2).step(torch.zeros(2, dtype=torch.float64))


# -- the fused step: every route of the kernel, the chunked loop's log-space redo, the live frame path ------


def log_space_filter(model, y: torch.Tensor, node_logb: torch.Tensor | None = None):
    """P(XH_t | y_1:t) and log p(y) by the textbook forward recursion in log space on the flattened model
    (torch.distributions densities, logsumexp over all K x K transitions): independent of the kernel.
    ``node_logb`` (T, L): use these emission log-densities instead (to leave a dtype's own rounding out)."""
    flat = model.flatten()
    if node_logb is None:
        mvn = torch.distributions.MultivariateNormal(flat.means.double(), covariance_matrix=flat.covariances.double())
        logb = mvn.log_prob(y.double()[:, None, :])  # (T, K)
    else:
        logb = node_logb.double()[:, flat.low_of]
    la = flat.log_init.double() + logb[0]
    rows = []
    for t in range(y.shape[0]):
        if t:
            la = torch.logsumexp(la[:, None] + flat.log_trans.double(), 0) + logb[t]
        p = torch.softmax(la, 0)
        rows.append(torch.zeros(model.num_high_states, dtype=torch.float64).index_add_(0, flat.high_of, p))
    return torch.stack(rows), torch.logsumexp(la, 0)


@pytest.mark.parametrize("mode", ["flat", "dense", "sparse"])
def test_every_route_equals_brute_force(tiny, mode):
    from ghdbn_torch.inference.exact import forward_filter

    kernel = tiny.kernel(mode)
    assert kernel.route(1) == mode and kernel.route(4096) == mode
    g = torch.Generator().manual_seed(3)
    y = synthetic_action(1, g, dim=2, length=4, dtype=torch.float64)
    post, ll = brute_force_filter(tiny, y)
    got, got_ll, _ = forward_filter(kernel, tiny.emission(), y[None].expand(3, -1, -1), None, time_chunk=2)
    assert torch.allclose(got, post.expand(3, -1, -1), atol=1e-10)
    assert torch.allclose(got_ll, ll.expand(3), rtol=1e-10)


def test_auto_route_by_batch_and_all_routes_agree(learned3):
    """auto takes the one-matmul route at small K·B and the structured one beyond; both equal the log-space
    recursion, in float64 and (looser) float32, through forward_filter and the live stream alike."""
    from ghdbn_torch.inference.exact import forward_filter

    model, _, _, (mu, sd) = learned3
    kernel = model.kernel()
    K = model.num_high_states * model.num_low_states
    small, big = 1, (1 << 18) // (K * K) + 1
    assert kernel.route(small) == "flat" and kernel.route(big) in ("dense", "sparse")
    g = torch.Generator().manual_seed(11)
    x = (synthetic_activity([1, 2, 0], g, dim=3, dtype=torch.float64)[0] - mu) / sd
    ref, ref_ll = log_space_filter(model, x)
    for B in (small, 5, big):
        xb = x[None].expand(B, -1, -1).contiguous()
        post, ll, _ = forward_filter(kernel, model.emission(), xb, None, time_chunk=50)
        assert torch.allclose(post, ref.expand(B, -1, -1), atol=1e-9)
        assert torch.allclose(ll, ref_ll.expand(B), rtol=1e-9)
    f = model.stream(2)
    rows = torch.stack([f.step(torch.stack([x[t], x[t]])) for t in range(len(x))], 1)
    assert torch.allclose(rows, ref.expand(2, -1, -1), atol=1e-9)
    assert torch.allclose(f.log_likelihood, ref_ll.expand(2), rtol=1e-9)
    m32 = GHDBN(3)
    m32.load_state_dict(model.state_dict())
    assert torch.allclose(m32.filter(x.float()).double(), ref, atol=1e-4)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_chunked_filter_redoes_underflowed_frames_in_log_space(dtype):
    """Frames where every node with a non-zero prediction has an emission that underflows (here the first
    frame of a chunk, one mid-chunk, the very first, and one of a padded stream): the chunked loop finds them
    after the chunk and redoes them; it equals the log-space recursion on the same emission densities and
    the stream frame by frame."""
    from ghdbn_torch.synthetic import random_ghdbn

    model = random_ghdbn(2, 12, seed=4, dtype=dtype)
    model.low_init = torch.zeros_like(model.low_init)
    model.low_init[:, 0] = 1.0  # every XH starts on node 0 only
    em = model.emission()
    near, far = em.means[0], em.means[(em.means - em.means[0]).norm(dim=-1).argmax()]
    x = near.repeat(3, 24, 1).to(dtype)
    x[:, 0] = near + 30 * (far - near)  # the first frame: only node 0 predicted, its density underflows
    x[1, 9] = near + 40 * (far - near)
    x[2, 8] = near + 40 * (far - near)  # the first frame of the second chunk
    lengths = torch.tensor([24, 24, 12])
    post = model.filter(x, lengths=lengths)  # the default chunk is longer than T: see the small one below
    from ghdbn_torch.inference.exact import forward_filter

    small, small_ll, _ = forward_filter(model.kernel(), em, x, lengths, time_chunk=8)
    assert torch.allclose(small, post, atol=1e-6 if dtype == torch.float32 else 1e-12)
    tol = dict(atol=1e-4, rtol=1e-4) if dtype == torch.float32 else dict(atol=1e-9, rtol=1e-9)
    for i in range(3):
        n = int(lengths[i])
        ref, ref_ll = log_space_filter(model, x[i, :n], em.log_prob(x[i, :n]))  # float32: its densities' rounding
        assert torch.allclose(small[i, :n].double(), ref, **tol)
        assert torch.allclose(small_ll[i].double(), ref_ll, **tol)
        assert bool((small[i, n:] == 0).all())
        f = model.stream()
        rows = torch.stack([f.step(x[i, t]) for t in range(n)])
        assert torch.allclose(rows, small[i, :n], atol=1e-6 if dtype == torch.float32 else 1e-12)


def test_live_frame_path_equals_log_prob_and_defers_to_the_full_check(learned3):
    model = learned3[0]
    em = model.emission()
    g = torch.Generator().manual_seed(2)
    y = torch.randn(4, 3, generator=g, dtype=torch.float64)
    assert torch.allclose(em.frame_log_prob(y, (4, 3)), em.log_prob(y), atol=1e-9, rtol=0)
    assert torch.allclose(em.frame_log_prob(y[0], (3,)), em.log_prob(y[:1]), atol=1e-9, rtol=0)
    assert em.frame_log_prob(y.float(), (4, 3)) is None  # another dtype
    assert em.frame_log_prob(y, (3,)) is None  # another shape
    for bad in (float("nan"), float("inf"), 1e300):
        z = y.clone()
        z[1, 2] = bad
        assert em.frame_log_prob(z, (4, 3)) is None
    from ghdbn_torch.inference.checks import check_frame

    for bad, kind in ((float("nan"), "NaN"), (1e300, "deviations")):
        f = model.stream()
        f.step(y[0])
        frame = y[1].clone()
        frame[0] = bad
        with pytest.raises(ValueError, match=kind):
            check_frame(frame, 3, None, em.means, scaling=(em.loc, em.scale))
        with pytest.raises(ValueError, match=kind):
            f.step(frame)
        assert f.t == 1  # the refused frame left the stream as it was


def test_filter_leaves_the_thread_s_subnormal_mode_as_it_was(learned3):
    """forward_filter flushes subnormals to zero on CPU while it runs (they slow its products many times
    over), and leaves the caller's setting as it found it, on or off."""
    model = learned3[0]
    x = torch.randn(20, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))

    def flushing() -> bool:
        return bool(torch.tensor([1e-40], dtype=torch.float32).mul_(1.0)[0] == 0)

    ref = model.filter(x)
    assert not flushing()
    if torch.set_flush_denormal(True):
        try:
            assert torch.allclose(model.filter(x), ref, atol=1e-12) and flushing()
        finally:
            torch.set_flush_denormal(False)
    assert not flushing()


def test_forward_pass_keeps_the_messages_it_is_asked_for(tiny):
    """forward_filter's ForwardPass: the joint messages summed over XL are the XH posterior (an independent
    recomputation of what ``high`` holds), their sum over XH is the ``keep="low"`` marginal, each frame's
    message sums to 1, and the posterior and log-likelihood do not depend on what is kept."""
    g = torch.Generator().manual_seed(5)
    y = torch.randn(3, 7, tiny.obs_dim, generator=g, dtype=tiny._like().dtype)
    lengths = torch.tensor([7, 4, 1])
    plain = forward_filter(tiny.kernel(), tiny.emission(), y, lengths)
    joint = forward_filter(tiny.kernel(), tiny.emission(), y, lengths, time_chunk=3, keep="joint")
    low = forward_filter(tiny.kernel(), tiny.emission(), y, lengths, keep="low")
    assert plain.messages is None and joint.messages.shape == (7, tiny.num_high_states, tiny.num_low_states, 3)
    assert torch.equal(plain.high, low.high) and torch.equal(plain.log_likelihood, low.log_likelihood)
    torch.testing.assert_close(joint.high, plain.high)
    live = (torch.arange(7)[:, None] < lengths[None, :])  # (T, B)
    torch.testing.assert_close(joint.messages.sum(2).permute(2, 0, 1) * live.T[..., None], plain.high)
    torch.testing.assert_close(joint.messages.sum(1), low.messages)
    torch.testing.assert_close(low.messages.sum(1), torch.ones(7, 3, dtype=y.dtype))
    with pytest.raises(ValueError, match="keep must be"):
        forward_filter(tiny.kernel(), tiny.emission(), y, lengths, keep="high")
