"""Imitation (paper III, IV-B): control law, autograd Jacobian, target inference, 2-D and NAO runs."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ghdbn_torch.cli import main
from ghdbn_torch.imitation.control import (ActionFilter, ParticleActionFilter, PlaneFeatureMap, damped_least_squares,
                                           desired_feature_motion, feature_precision, node_precisions)
from ghdbn_torch.imitation.demos import Standardiser, learn_skill, renumber_after_merges
from ghdbn_torch.imitation.envs import Plane2D
from ghdbn_torch.imitation.experiment import run_experiment
from ghdbn_torch.imitation.loop import ImitationConfig, Imitator


@pytest.fixture(scope="module")
def skill():
    return learn_skill(10, seed=0, merge_threshold=None)


def test_skill_is_learned_unsupervised_with_an_approach_and_a_dislocate_state(skill):
    assert skill.model.num_high_states >= 2
    assert {"approach", "dislocate"} <= set(skill.names)
    # every clip aimed at the object went to an approach state, every one at the target to a dislocate one
    for r in skill.reports:
        assert skill.names[r["high_state"]] == ("approach" if r["aim"] == "object" else "dislocate") or r["merged"]
    assert skill.actions_per_activity == 2


@pytest.mark.parametrize("batch", [1, 4])
def test_desired_feature_motion_is_the_probability_weighted_sum(batch):
    g = torch.Generator().manual_seed(3)
    L, D = 6, 3
    p = torch.rand(batch, L, generator=g, dtype=torch.float64)
    means = torch.randn(L, D, generator=g, dtype=torch.float64)
    y = torch.randn(batch, D, generator=g, dtype=torch.float64)
    got = desired_feature_motion(p, means, y, gain=1.5)
    for b in range(batch):
        want = sum(float(p[b, k] / p[b].sum()) * (means[k] - y[b]) for k in range(L)) * 1.5
        torch.testing.assert_close(got[b], want)
    # with node precisions: W^-1 sum_l p_l P_l (mu_l - y), W = sum_l p_l P_l, checked by hand
    A = torch.randn(L, D, D, generator=g, dtype=torch.float64)
    prec = A @ A.transpose(-1, -2) + 0.5 * torch.eye(D, dtype=torch.float64)
    got = desired_feature_motion(p, means, y, precisions=prec)
    for b in range(batch):
        w = p[b] / p[b].sum()
        W = sum(w[k] * prec[k] for k in range(L))
        pull = sum(w[k] * prec[k] @ (means[k] - y[b]) for k in range(L))
        torch.testing.assert_close(got[b], torch.linalg.solve(W, pull))
        torch.testing.assert_close(feature_precision(p, prec)[b], W)
    # equal covariances: the precision-weighted law is the plain one
    same = prec[:1].expand(L, -1, -1)
    torch.testing.assert_close(desired_feature_motion(p, means, y, precisions=same),
                               desired_feature_motion(p, means, y))


def test_damped_least_squares_closed_forms():
    g = torch.Generator().manual_seed(0)
    J = torch.randn(5, 3, 2, generator=g, dtype=torch.float64)
    e = torch.randn(5, 3, generator=g, dtype=torch.float64)
    lam = 0.3
    want = J.transpose(-1, -2) @ torch.linalg.solve(J @ J.transpose(-1, -2) + lam**2 * torch.eye(3, dtype=J.dtype),
                                                    e[..., None])
    torch.testing.assert_close(damped_least_squares(J, e, lam), want[..., 0])
    # with a weight and an offset it minimises |J du - e|^2_W + lam^2 |du + c|^2: gradient zero
    W = torch.diag_embed(torch.rand(5, 3, generator=g, dtype=torch.float64) + 0.1)
    c = torch.randn(5, 2, generator=g, dtype=torch.float64)
    du = damped_least_squares(J, e, lam, W, c).requires_grad_(True)
    r = (J @ du[..., None])[..., 0] - e
    obj = ((r[..., None, :] @ W @ r[..., :, None]).sum() + lam**2 * ((du + c) ** 2).sum())
    (grad,) = torch.autograd.grad(obj, du)
    assert grad.abs().max() < 1e-9


def _state(B, g, held=False):
    hand = torch.rand(B, 2, generator=g, dtype=torch.float64) * 200 + 40
    nxt = hand + torch.randn(B, 2, generator=g, dtype=torch.float64) * 4
    obj = torch.rand(B, 2, generator=g, dtype=torch.float64) * 200 + 40
    target = torch.rand(B, 2, generator=g, dtype=torch.float64) * 200 + 40
    return hand, nxt, (obj, target, torch.full((B,), held), torch.zeros(B, 2, dtype=torch.float64),
                       torch.tensor([True, False] * (B // 2))), (target - hand).norm(dim=-1)


@pytest.mark.parametrize("held", [False, True])
def test_feature_jacobian_from_autograd_equals_finite_differences(held):
    g = torch.Generator().manual_seed(1)
    f64 = dict(dtype=torch.float64)
    stdz = Standardiser(torch.tensor([0.5, 0.6, 0.6], **f64), torch.tensor([0.4, 0.6, 0.5], **f64))
    fmap = PlaneFeatureMap(stdz, fps=25.0, contact_radius=21.0, softness=3.0)
    hand, nxt, state, scale = _state(6, g, held)
    state[0][:2] = nxt[:2] + torch.tensor([[15.0, 9.0], [-12.0, 14.0]], dtype=torch.float64)  # near contact
    F, J = fmap.jacobian(hand, nxt, *state, scale)
    torch.testing.assert_close(F, fmap(hand, nxt, *state, scale))
    eps = 1e-5
    for k in range(2):
        d = torch.zeros_like(nxt)
        d[:, k] = eps
        fd = (fmap(hand, nxt + d, *state, scale) - fmap(hand, nxt - d, *state, scale)) / (2 * eps)
        torch.testing.assert_close(J[:, :, k], fd, rtol=1e-5, atol=1e-6)


def test_control_step_moves_the_features_toward_the_weighted_nodes(skill):
    im = Imitator(skill)
    env = Plane2D()
    env.reset(np.random.default_rng(4))
    fmap = im.feature_map(env)
    like = skill.model.low_init
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=like.dtype)[None]  # noqa: E731
    hand, obj, target = t(env.hand), t(env.obj), t(env.target)
    state = (obj, target, torch.tensor([False]), torch.zeros(1, 2), torch.tensor([True]))
    scale = (obj - hand).norm(dim=-1)
    filt = ActionFilter(skill.model, torch.tensor([skill.names.index("approach")]))
    y = fmap(hand, hand, *state, scale)
    filt.update(y)
    prev = hand
    for _ in range(12):
        nxt, dy = im.control(fmap, filt, y, hand, prev, state, scale, env.max_step)
        pred = filt.predict(im.config.lookahead)
        prec = node_precisions(skill.model.emission())
        torch.testing.assert_close(dy, desired_feature_motion(pred, skill.model.means, y, precisions=prec))
        W = feature_precision(pred, prec)
        y_star = y + dy

        def cost(f, y_star=y_star, W=W):
            e = f - y_star
            return float(e @ W[0] @ e[0])

        y_next = fmap(hand, nxt, *state, scale)
        # the step ends closer to where the nodes pull than keeping the hand still would
        assert cost(y_next) <= cost(fmap(hand, hand, *state, scale)) + 1e-6
        filt.update(y_next)
        prev, hand, y = hand, nxt, y_next
    assert float((obj - hand).norm()) < float(scale)  # and the hand went toward the object


def _constructed(kind):
    """Scenes built to tell the pairings apart: object and target swapped between cases."""
    a, b, h = [80.0, 70.0], [240.0, 170.0], [230.0, 60.0]
    if kind == "empty":
        return dict(hand=h, obj=a, target=b), False
    if kind == "empty-swapped":
        return dict(hand=h, obj=b, target=a), False
    if kind == "empty-target-nearer":
        return dict(hand=[200.0, 150.0], obj=a, target=b), False
    if kind == "holding":
        return dict(hand=a, obj=[a[0] + 2.0, a[1] - 1.0], target=b), True
    return dict(hand=b, obj=[b[0] - 1.0, b[1] + 2.0], target=a), True


@pytest.mark.parametrize("kind", ["empty", "empty-swapped", "empty-target-nearer", "holding", "holding-swapped"])
def test_target_inference_picks_the_right_pairing(skill, kind):
    im = Imitator(skill)
    env = Plane2D()
    where, hold = _constructed(kind)
    env.reset(0, **where)
    if hold:
        assert env.grasp()
    pairing = im.infer(env)
    want = ("dislocate", "target") if hold else ("approach", "object")
    assert (pairing.name, pairing.aim) == want, pairing.scores
    finite = np.isfinite(pairing.scores)
    assert pairing.scores[pairing.high, ("object", "target").index(pairing.aim)] == pairing.scores[finite].max()


def test_2d_imitation_succeeds_from_random_scenes(tmp_path, capsys):
    assert main(["imitate", "--scene", "2d", "--trials", "10", "--seed", "7", "--out", str(tmp_path), "--quiet"]) == 0
    res = json.loads((tmp_path / "results.json").read_text())
    default = ImitationConfig()  # what the CLI runs
    assert res["filter"]["state_filter"] == default.state_filter == "particle"
    assert res["filter"]["num_particles"] == default.num_particles
    st = res["structure"]
    assert st["num_actions"] == 2 and st["num_xh"] == res["skill"]["num_high_states"]
    printed = capsys.readouterr().out
    assert "state filter: particle" in printed and f"{st['num_xh']} XH for 2 actions" in printed
    assert res["trials"] == 10 and len(res["outcomes"]) == 10
    assert res["success_rate"] >= 0.9
    for o in res["outcomes"]:
        assert set(o) >= {"trial", "success", "actions", "aims", "final_distance_px"}
        if o["success"]:
            assert o["actions"] == ["approach", "dislocate"] and o["final_distance_px"] <= 10
    assert (tmp_path / "strip.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_nao_imitation_writes_results_and_a_readable_video(tmp_path):
    from ghdbn_torch.robot import read_video

    res = run_experiment(robot="nao", trials=2, seed=3, out=tmp_path, progress=False)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["trials"] == 2 and on_disk["success_rate"] == res["success_rate"]
    assert res["success_rate"] >= 0.5
    frames = read_video(tmp_path / "nao.mp4")
    assert frames.shape[0] == res["outcomes"][0]["frames"] + 2 or frames.shape[0] > 20
    assert frames.shape[-1] == 3 and frames.std() > 1  # a real picture, not a blank
    assert (tmp_path / "strip.png").exists()


def test_cli_rejects_bad_input(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["imitate", "--trials", "0", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["imitate", "--scene", "2d", "--robot", "nao", "--out", str(tmp_path)])
    with pytest.raises(SystemExit) as e:  # argparse refuses a negative count, exit 2
        main(["imitate", "--scene", "2d", "--trials", "1", "--record", "-1", "--out", str(tmp_path)])
    assert e.value.code == 2


def test_particle_state_filter_converges_to_the_exact_one(skill):
    """The loop's particle filter (paper III) estimates the same P(XL | y, XH) as the exact filter."""
    model = skill.model
    g = torch.Generator().manual_seed(0)
    high = torch.tensor([0, 1])
    ys = [torch.randn(2, model.obs_dim, generator=g, dtype=model.low_init.dtype) * 0.3 + model.means[i % 3]
          for i in range(12)]
    errors = []
    for N in (64, 8192):
        exact, smc = ActionFilter(model, high), ParticleActionFilter(model, high, N, torch.Generator().manual_seed(1))
        tv = []
        for y in ys:
            tv.append(0.5 * (exact.update(y) - smc.update(y)).abs().sum(-1).mean())
        errors.append(float(torch.stack(tv).mean()))
        assert torch.allclose(smc.alpha.sum(-1), torch.ones(2, dtype=smc.alpha.dtype), atol=1e-5)
    assert errors[1] < errors[0] and errors[1] < 0.03, errors
    a = ParticleActionFilter(model, high, 128, torch.Generator().manual_seed(3))
    b = ParticleActionFilter(model, high, 128, torch.Generator().manual_seed(3))
    assert all(torch.equal(a.update(y), b.update(y)) for y in ys), "same seed, same result"


@pytest.mark.parametrize("state_filter,num_particles", [("exact", 1000), ("particle", 300)])
def test_results_name_the_state_filter_that_ran(skill, state_filter, num_particles):
    config = ImitationConfig(state_filter=state_filter, num_particles=num_particles)
    res = run_experiment(robot="2d", trials=2, seed=5, skill=skill, config=config, progress=False)
    f = res["filter"]
    assert f["state_filter"] == state_filter
    if state_filter == "exact":
        assert f["class"] == "ActionFilter" and "num_particles" not in f
    else:
        assert f["class"] == "ParticleActionFilter" and f["num_particles"] == 300
    for o in res["outcomes"]:
        assert [x["state_filter"] for x in o["state_filters"]] == [state_filter] * len(o["actions"])
        assert o["actions"] == [skill.names[h] for h in o["high_states"]]


def test_skill_reports_its_structure_against_the_demonstrated_actions(skill):
    st = skill.structure()
    # every demonstrated activity is approach then dislocate, each cut into its two movements
    assert [a for a, _ in st["assignment"]] == ["approach", "dislocate"] * 10
    assert [h for _, h in st["assignment"]] == [r["high_state"] for r in skill.reports]  # no merge: as learned
    assert st["num_actions"] == 2 and st["num_xh"] == len({h for _, h in st["assignment"]})
    assert st["num_xh"] == skill.model.num_high_states
    by_action = {a: {h for b, h in st["assignment"] if b == a} for a in ("approach", "dislocate")}
    assert st["exact"] == (all(len(v) == 1 for v in by_action.values())
                           and not by_action["approach"] & by_action["dislocate"])
    assert st["exact"] == (st["adjusted_rand"] == pytest.approx(1.0))
    assert skill.summary()["structure"] == st


def test_skill_has_one_xh_per_demonstrated_action_decided_on_the_whole_map(skill):
    """The default structure ("map-first-revised", the recognition protocol's decision): against the generator's
    actions of the clips, exactly one XH per action, and every clip learned in the XH that learn_demos decided for
    it; the criterion chosen is recorded."""
    from ghdbn_torch.experiments.protocol import learn_demos
    from ghdbn_torch.imitation.demos import Standardiser, demo_clips

    st = skill.structure()
    assert st["exact"] and st["num_xh"] == 2 and sorted(skill.names) == ["approach", "dislocate"]
    clips = demo_clips(10, 0)
    stdz = Standardiser.fit([c.features for c in clips])
    decided = learn_demos([stdz(c.features) for c in clips],
                          {"structure": "map-first-revised", "growth": "auto", "e_max": 0.6, "prob_floor": 1e-4,
                           "eta": 0.05, "scaling": "none", "merge_threshold": None}).assignment
    assert [r["decided_high_state"] for r in skill.reports] == decided == [r["final_high_state"] for r in skill.reports]
    assert [r["action"] for r in skill.reports] == [c.action for c in clips]
    assert skill.model.growth_selected["growth"] in ("spread", "gaussian")
    with pytest.raises(ValueError, match="structure must be one of"):
        learn_skill(1, seed=0, structure="offline")


@pytest.mark.parametrize("seed", [2, 6])
def test_revised_structure_mends_the_seeds_where_the_unrevised_map_grows_a_third_xh(seed):
    """Seeds where "map-first" (occupancy, not revised) grows 3 XH for the 2 demonstrated actions: the default
    finds one XH per action, checked against the generator's action of every clip."""
    old = learn_skill(10, seed=seed, merge_threshold=None, structure="map-first").structure()
    new = learn_skill(10, seed=seed, merge_threshold=None).structure()
    assert old["num_xh"] == 3 and not old["exact"]
    assert new["exact"] and new["num_xh"] == 2


def test_assignments_are_renumbered_through_merges():
    # 5 states; 2 merged into 0 and 3 into 1: states 0, 1, 4 remain as 0, 1, 2
    assert [renumber_after_merges(h, [(0, 2), (1, 3)], 5) for h in range(5)] == [0, 1, 0, 1, 2]
    # a chain: 2 into 1, then 1 into 0; 3 is left, renumbered past the two removed below it
    assert [renumber_after_merges(h, [(1, 2), (0, 1)], 4) for h in range(4)] == [0, 0, 0, 1]
    assert renumber_after_merges(3, [], 4) == 3
    with pytest.raises(ValueError, match="not one of the 4 states"):
        renumber_after_merges(4, [], 4)


@pytest.mark.parametrize("criterion", ["spread", "gaussian"])
def test_skill_structure_takes_a_named_criterion(criterion):
    """A criterion named leaves the protocol's decision nothing to choose: no record, that criterion learned."""
    skill = learn_skill(6, seed=0, merge_threshold=None, growth=criterion)
    assert getattr(skill.model, "growth_selected", None) is None and skill.model.config["growth"] == criterion
