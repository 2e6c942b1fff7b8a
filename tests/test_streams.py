"""Live streams by id (:mod:`ghdbn_torch.inference.streams`): interleaved adds, drops, resets and masked
steps with random ids equal to one separate :class:`StreamingFilter` per stream, and to ``model.filter`` on
the frames each stream took since it last (re)started. Float64, to 1e-12 (a column of a batched product
is not bitwise a batch of one)."""
from __future__ import annotations

import random

import numpy as np
import pytest
import torch

TOL = dict(rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def model(learned3):
    return learned3[0]


def _frames(model, n, seed):
    """n frames near the model's nodes (in the user's units), so every XH is in play."""
    g = torch.Generator().manual_seed(seed)
    means = model.means
    pick = torch.randint(0, means.shape[0], (n,), generator=g)
    return means[pick] + 0.3 * torch.randn(n, means.shape[1], generator=g, dtype=means.dtype)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_interleaved_add_drop_reset_equal_separate_streams(model, seed):
    rng = random.Random(seed)
    ks = model.streams(capacity=2)  # small, so that it grows while running
    ref, taken = {}, {}  # id -> its own StreamingFilter, and the frames it took since (re)start
    pool = _frames(model, 4000, seed)
    pos, next_id, checked = 0, 0, 0
    for _ in range(250):
        op = rng.random()
        if op < 0.12 or not ref:
            new = [f"s{next_id + k}" if rng.random() < 0.5 else next_id + k for k in range(rng.randint(1, 3))]
            next_id += len(new)
            ks.add(*new)
            for i in new:
                ref[i], taken[i] = model.stream(), []
        elif op < 0.2:
            i = rng.choice(list(ref))
            ks.drop(i)
            del ref[i], taken[i]
        elif op < 0.26:
            i = rng.choice(list(ref))
            ks.reset(i)
            ref[i], taken[i] = model.stream(), []
        else:
            ids = rng.sample(list(ref), rng.randint(1, len(ref)))  # a random subset, in random order
            y = pool[pos:pos + len(ids)]
            pos += len(ids)
            out = ks.step(ids, y)
            assert out.shape == (len(ids), model.num_high_states)
            for k, i in enumerate(ids):
                torch.testing.assert_close(out[k], ref[i].step(y[k]), **TOL)
                taken[i].append(y[k])
                checked += 1
        assert sorted(map(str, ks.ids)) == sorted(map(str, ref))
    assert checked > 300 and ks.capacity > 2
    for i, f in ref.items():  # the stream's state equals its own filter's and the offline filter's
        assert ks.frames_seen(i) == len(taken[i]) == f.t
        torch.testing.assert_close(ks.log_likelihood(i), f.log_likelihood, **TOL)
        if taken[i]:
            y = torch.stack(taken[i])
            torch.testing.assert_close(ks.posterior(i), model.filter(y)[-1], **TOL)
            torch.testing.assert_close(ks.log_likelihood(i), model.log_likelihood(y), rtol=1e-12, atol=1e-9)


def test_a_dropped_slot_is_reused_fresh_and_steps_leave_the_others_alone(model):
    y = _frames(model, 12, 5)
    ks = model.streams(["a", "b"], capacity=2)
    ks.step(["a", "b"], y[:2])
    before_b = ks.posterior("b").clone(), ks.log_likelihood("b")
    for t in range(2, 6):
        ks.step(["a"], y[t:t + 1])  # masked: b does not move
    torch.testing.assert_close(ks.posterior("b"), before_b[0], rtol=0, atol=0)
    assert ks.log_likelihood("b") == before_b[1] and ks.frames_seen("b") == 1
    ks.drop("a")
    ks.add("c")  # takes a's slot: starts fresh, not from a's message
    assert ks.capacity == 2 and ks.frames_seen("c") == 0 and float(ks.log_likelihood("c")) == 0.0
    out = ks.step({"c": y[6], "b": y[7]})  # the mapping form
    torch.testing.assert_close(out[0], model.filter(y[6:7])[0], **TOL)
    torch.testing.assert_close(out[1], model.filter(torch.stack([y[1], y[7]]))[-1], **TOL)
    assert ks.step([], torch.zeros(0, 3, dtype=torch.float64)).shape == (0, model.num_high_states)


def test_bad_ids_and_shapes_are_refused_and_change_nothing(model):
    y = _frames(model, 4, 6).double()
    ks = model.streams([1, 2])
    ks.step([1, 2], y[:2])
    state = (ks._alpha.clone(), ks._loglik.clone(), list(ks._frames))

    def unchanged():
        assert torch.equal(ks._alpha, state[0]) and torch.equal(ks._loglik, state[1]) and ks._frames == state[2]
        assert ks.ids == [1, 2]

    with pytest.raises(ValueError, match=r"unknown stream id\(s\) \[3\]"):
        ks.step([1, 3], y[:2])
    with pytest.raises(ValueError, match=r"\[1\] given more than once"):
        ks.step([1, 1], y[:2])
    with pytest.raises(ValueError, match=r"frame must have shape \(2, 3\), got \(3, 3\)"):
        ks.step([1, 2], y[:3])
    with pytest.raises(ValueError, match=r"shape \(2, 3\), got \(2, 2\)"):
        ks.step([1, 2], y[:2, :2])
    with pytest.raises(ValueError, match="NaN"):
        ks.step([1], torch.full((1, 3), float("nan"), dtype=torch.float64))
    with pytest.raises(TypeError, match="floating dtype"):
        ks.step([1], torch.zeros(1, 3, dtype=torch.long))
    with pytest.raises(TypeError, match="sequence of stream ids"):
        ks.step(1, y[:1])
    with pytest.raises(TypeError, match="frames .* are needed"):
        ks.step([1])
    with pytest.raises(ValueError, match=r"mapping must have shape \(3,\)"):
        ks.step({1: y[0], 2: y[1, :2]})
    with pytest.raises(ValueError, match=r"already open"):
        ks.add(3, 2)  # all or none: 3 is not opened either
    assert 3 not in ks
    with pytest.raises(ValueError, match=r"unknown stream id\(s\) \[7\]"):
        ks.drop(1, 7)  # all or none: 1 stays
    with pytest.raises(ValueError, match=r"unknown stream id"):
        ks.reset(7)
    with pytest.raises(TypeError, match="hashable"):
        ks.add([4])
    with pytest.raises(ValueError, match="given more than once"):
        ks.add(5, 5)
    with pytest.raises(ValueError, match="no frame"):
        model.streams(["x"]).posterior("x")
    with pytest.raises(ValueError, match="capacity"):
        model.streams(capacity=0)
    unchanged()
    # numpy frames are taken as well
    out = ks.step([2], np.asarray(y[2:3]))
    assert out.shape == (1, model.num_high_states)


def test_repeated_steps_of_the_same_streams_stay_equal_through_changes(model):
    """The step of the same ids as the last one skips the checks it already made (every slot in order: in
    place); adds, drops and resets between such steps are seen."""
    y = _frames(model, 40, 7)
    ks = model.streams(["a", "b"], capacity=2)
    ref = {"a": model.stream(), "b": model.stream()}
    script = [["a", "b"]] * 3 + [["b"]] * 2 + ["reset a", ["a", "b"], ["a", "b"], "drop b", "add c", ["a", "c"],
                                               ["a", "c"], ["c"], ["c"]]
    t = 0
    for op in script:
        if isinstance(op, str):
            verb, i = op.split()
            getattr(ks, verb)(i)
            if verb == "drop":
                del ref[i]
            else:
                ref[i] = model.stream()
            continue
        out = ks.step(op, y[t:t + len(op)])
        for k, i in enumerate(op):
            torch.testing.assert_close(out[k], ref[i].step(y[t + k]), **TOL)
        t += len(op)
    with pytest.raises(ValueError, match=r"shape \(1, 3\), got \(2, 3\)"):
        ks.step(["c"], y[:2])  # the planned step checks its frames too
    with pytest.raises(TypeError, match="are needed"):
        ks.step(["c"])


@pytest.mark.parametrize("method", ["particle", "rbpf"])
def test_particle_streams_by_id_equal_separate_particle_streams_draw_for_draw(model, method):
    """Each id has its own generator (``generators(id)`` at each add and reset): interleaved adds, drops, resets
    and steps of random subsets give exactly the results of separate particle streams with those generators."""
    rng = random.Random(4)
    seeds = iter(range(100, 10_000))
    issued = {}

    def generators(i):
        issued[i] = next(seeds)
        return torch.Generator().manual_seed(issued[i])

    def separate(i):
        return model.stream(method=method, num_particles=64, generator=torch.Generator().manual_seed(issued[i]),
                            ess_threshold=0.7)

    ks = model.streams(["a", "b"], method=method, num_particles=64, generators=generators, ess_threshold=0.7)
    ref = {i: separate(i) for i in ("a", "b")}
    pool, pos = _frames(model, 400, 8), 0
    for n in range(60):
        op = rng.random()
        if op < 0.1:
            ks.add(n)
            ref[n] = separate(n)
        elif op < 0.15 and len(ref) > 1:
            i = rng.choice(list(ref))
            ks.drop(i)
            del ref[i]
        elif op < 0.22:
            i = rng.choice(list(ref))
            ks.reset(i)
            ref[i] = separate(i)
        else:
            ids = rng.sample(list(ref), rng.randint(1, len(ref)))
            out = ks.step(ids, pool[pos:pos + len(ids)])
            for k, i in enumerate(ids):
                assert torch.equal(out[k], ref[i].step(pool[pos + k])), (n, i)
                assert torch.equal(ks.posterior(i), out[k])
            pos += len(ids)
    for i, f in ref.items():
        assert ks.frames_seen(i) == f.t and torch.equal(ks.log_likelihood(i), f.log_likelihood)


def test_stream_set_options_are_checked(model):
    with pytest.raises(TypeError, match=r"method='exact'\) got unexpected keyword argument\(s\) \['generators'\]"):
        model.streams(generators=lambda i: torch.Generator())
    with pytest.raises(TypeError, match=r"\['resampling'\]"):
        model.streams(resampling="systematic")
    with pytest.raises(ValueError, match="method must be one of"):
        model.streams(method="viterbi")
    with pytest.raises(ValueError, match="resampl"):
        model.streams(method="particle", resampling="nope")
    with pytest.raises(TypeError, match="generators must be None or a callable"):
        model.streams(method="rbpf", generators=torch.Generator())
    ps = model.streams(["x"], method="particle", num_particles=16)
    with pytest.raises(ValueError, match=r"unknown stream id\(s\) \['y'\]"):
        ps.step(["x", "y"], _frames(model, 2, 0))
    with pytest.raises(ValueError, match=r"shape \(1, 3\)"):
        ps.step(["x"], _frames(model, 2, 0))
    assert ps.frames_seen("x") == 0  # nothing moved
    with pytest.raises(ValueError, match="no frame"):
        ps.posterior("x")
