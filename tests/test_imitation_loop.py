"""The imitation loop's failure modes found on the tuning seeds (issue 12 item 4), each checked against
the scene's ground truth: where the object ends, what the hand holds, what the first action must aim at.

Each scene is one the loop failed in before the fix (the seeds are tuning seeds, 0-9): a dislocate
aimed at the object it carries (seed 1), the object left beside the target by a grasp far off its
centre, and an approach aimed at a target that lies on the way to the object (seed 8).
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from ghdbn_torch.imitation.control import PlaneFeatureMap
from ghdbn_torch.imitation.demos import Standardiser, learn_skill
from ghdbn_torch.imitation.envs import Plane2D
from ghdbn_torch.imitation.loop import Imitator


def _log(im: Imitator) -> dict:
    return {"hand": [], "obj": [], "held": [], "features": [], "high": [], "frames": [], "record": False,
            "stream": im.model.stream()}


@pytest.fixture(scope="module")
def skills() -> dict:
    return {}


def _skill(skills: dict, seed: int):
    if seed not in skills:
        skills[seed] = learn_skill(10, seed=seed, merge_threshold=None)
    return skills[seed]


def test_a_held_object_is_never_an_aim_and_the_carried_object_reaches_the_target(skills):
    # seed 1, trial 3 after its approach: the hand holds the object 4 px off its centre; before the fix the
    # loop chose (dislocate, object), which no motion can finish, and carried the object away for 147 steps
    im = Imitator(_skill(skills, 1))
    env = Plane2D()
    env.reset(0, hand=[153.95, 180.26], obj=[149.96, 180.98], target=[49.21, 66.22])
    assert env.grasp()
    pairing = im.infer(env)
    assert np.isneginf(pairing.scores[:, 0]).all(), pairing.scores  # no pairing aimed at the held object
    assert pairing.aim == "target" and pairing.name == "dislocate"
    record = im.perform(env, pairing, _log(im))
    assert record.ended and record.released and not env.held
    assert np.linalg.norm(env.obj - env.target) <= 10.0  # ground truth: the object lies on the target


def test_the_carried_object_not_the_hand_is_brought_to_the_target(skills):
    # the hand closed 15 px from the object's centre (contact reaches 21 px); the demonstrations' hands hold
    # it within 2 px, so measuring the hand against the target would leave the object ~15 px beside it
    im = Imitator(_skill(skills, 0))
    env = Plane2D()
    env.reset(0, hand=[230.0, 160.0], obj=[242.0, 169.0], target=[70.0, 60.0])
    assert env.grasp() and np.linalg.norm(env.offset) == pytest.approx(15.0)
    pairing = im.infer(env)
    assert (pairing.name, pairing.aim) == ("dislocate", "target")
    record = im.perform(env, pairing, _log(im))
    assert record.ended and not env.held
    assert np.linalg.norm(env.obj - env.target) <= 10.0


def test_feature_map_measures_the_carried_object_against_the_goal():
    f64 = dict(dtype=torch.float64)
    stdz = Standardiser(torch.zeros(3, **f64), torch.ones(3, **f64))  # identity: raw features come out
    fmap = PlaneFeatureMap(stdz, fps=25.0, contact_radius=21.0)
    hand, nxt = torch.tensor([[100.0, 100.0]], **f64), torch.tensor([[104.0, 103.0]], **f64)
    offset = torch.tensor([[12.0, -9.0]], **f64)
    target = torch.tensor([[40.0, 20.0]], **f64)
    for held in (True, False):
        F = fmap(hand, nxt, hand + offset, target, torch.tensor([held]), offset, torch.tensor([False]),
                 torch.tensor([50.0], **f64))
        point = nxt + offset if held else nxt  # by hand: the held object, else the hand
        assert float(F[0, 0]) == pytest.approx(float((target - point).norm()) / 50.0)


def test_first_action_aims_at_the_object_when_the_target_lies_on_the_way(skills):
    # seed 8, trial 24: the target lies between the hand and the object, nearer; imagined for only one
    # demonstration's length the approach to the object had not ended yet, and the loop approached the
    # target, then the object, and never dislocated it (a "double approach")
    skill = _skill(skills, 8)
    im = Imitator(skill)
    env = Plane2D()
    env.reset(0, hand=[261.67, 89.45], obj=[109.85, 174.71], target=[187.30, 121.27])
    pairing = im.infer(env)
    assert (pairing.name, pairing.aim) == ("approach", "object"), pairing.scores
    run = im.run(env)
    assert run.action_names == ["approach", "dislocate"] and run.aims == ["object", "target"]
    assert not env.held and np.linalg.norm(env.obj - env.target) <= 10.0
