"""Merging needs a clear repeat: many tracked demonstrations must not let one action swallow another.

Regression for a failure seen with 12 demonstrations per action on the scene data: a hit
demonstration that its best XH explained only just well enough not to grow scored within
``merge_threshold`` under the dislocate XH and an approach XH, which then merged, and the next
such hit merged the dislocate XH away (dislocate recognition fell to 0 %). Ground truth: the
generator's action of each demonstration (never shown to the model).
"""
import warnings

import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.experiments.data import video_features
from ghdbn_torch.scenes import make_dataset, render_episode
from ghdbn_torch.vision import track_video

ORDER = ("dislocate", "approach", "hit")


@pytest.fixture(scope="module")
def many_demos(tmp_path_factory):
    """12 tracked single-action demonstrations per action (the singles of four data sets)."""
    out = tmp_path_factory.mktemp("merge-guard")
    pool = {a: [] for a in ORDER}
    for seed in (0, 10, 11, 12):
        for i, ep in enumerate(make_dataset(24, seed)):
            if len(ep.segments) != 1 or ep.segments[0][0] not in ORDER:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                track = track_video(render_episode(ep, out / f"s{seed}_{i}.mp4"))
            pool[ep.segments[0][0]].append(video_features(track, 3))
    demos = [(a, f) for a in ORDER for f in pool[a][:12]]
    x = torch.cat([f for _, f in demos])
    mean, std = x.mean(0), x.std(0)
    return [(a, ((f - mean) / std).float()) for a, f in demos]


def _owners(demos, **kwargs):
    """The XH each action's demonstrations end up in, by majority, after learning them all."""
    # merging on, as in the paper, in the regime it was measured in (prob_floor 1e-4, eta 0.05, and the
    # features standardised above by all the demonstrations, taken as they are: scaling "none")
    model = GHDBN(obs_dim=3, **{"growth": "adapt", "merge_threshold": 0.05, "prob_floor": 1e-4, "eta": 0.05,
                                "scaling": "none", **kwargs})
    states = []
    for _, d in demos:
        before = model.num_high_states
        r = model.learn(d)
        alive = list(range(before))  # merges name the states as they were before this demonstration
        for keep, drop in r.merged:
            states = [keep if s == drop else s for s in states]
            alive.remove(drop)
        states = [alive.index(s) for s in states] + [r.high_state]
    owners = {}
    for a in ORDER:
        mine = [s for (b, _), s in zip(demos, states) if b == a]
        owners[a] = max(set(mine), key=mine.count)
    return owners, model


def test_many_demonstrations_keep_every_action(many_demos):
    assert len(many_demos) == 36
    owners, model = _owners(many_demos)
    assert len(set(owners.values())) == 3, f"an action lost its XH: {owners}"
    assert model.config["merge_max_gain"] == pytest.approx(model.config["growth_threshold"] / 2)


def test_without_the_guard_dislocate_is_swallowed(many_demos):
    """The same data with merging on any assigned demonstration (the old rule): the test above can fail."""
    owners, _ = _owners(many_demos, merge_max_gain=float("inf"))
    assert len(set(owners.values())) < 3
