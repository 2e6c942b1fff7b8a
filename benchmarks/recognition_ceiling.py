"""How far online recognition can go on these features: supervised references with far more data.

    python benchmarks/recognition_ceiling.py [--seeds 0 1 ... 9] [--pool 40] [--states 3 5 8]
                                             [--gru-epochs 150] [--no-gru] [--out FILE]

The test set is, for each seed, its 12 composite videos, scored as ``ghdbn experiment
recognition`` scores them (online, frame by frame, idle frames left out, mean diagonal of the
confusion matrix). Every video goes through rendering and the tracker and the same three
features (paper IV-A). Rows:

* ``GHDBN, 3 demos/action``: the experiment's own model (no labels; the protocol's default: the structure decided
  on all the demonstrations, then each XH's own chain fitted to them, ``refine``), the seed's own 3 single-action
  demonstrations per action;
* ``GHDBN, labelled assignment``: the same model and learning rule, each demonstration assigned by
  hand to its action's XH (``learn(demo, high_state=k)``, no growth test, no merge), and each XH
  named after its action: the model's capacity without the unsupervised growth decisions, on the shared map
  learned online; ``+ refine``: then each XH's own chain fitted to its demonstrations (``refine``);
* ``GHDBN, ... pool``: our model learning the pool's single-action videos, with and without labels;
* ``hmmlearn S states, 3 demos/action``: the experiment's supervised baseline (S = 3 there);
* ``hmmlearn S states, pool``: the same supervised switching HMM trained on the single-action
  videos of ``--pool`` further data sets (seeds 5000 + j: 3 per action each, so 120 per action
  at 40 sets): what an online HMM-type recogniser reaches with labels and 40 times the data;
* ``GRU, pool composites``: a supervised causal 2-layer GRU (64 units) trained, with per-frame
  labels, on the pool's *composite* videos, i.e. on the test distribution itself, with the order
  in which actions follow each other in an activity; classified online by the argmax over the
  three scored actions. It bounds what the features carry for an online classifier that has seen
  activities, which a learner of single demonstrations cannot see.

Each row prints the mean over seeds, its spread and the per-seed figures. The rows also go to
``benchmarks/results/recognition_ceiling.json`` (``--out``), which ``benchmarks/report.py`` renders.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script

from ghdbn_torch.experiments.baseline import hmmlearn_available
from ghdbn_torch.experiments.data import VideoSet
from ghdbn_torch.experiments.metrics import score
from ghdbn_torch import GHDBN
from ghdbn_torch.experiments.recognition import DEFAULT_MODEL, PAPER_ORDER, RecognitionConfig, recognise
from ghdbn_torch.experiments.runner import run_baseline
from ghdbn_torch.models.refine import DEFAULT_STATES, refine
from ghdbn_torch.scenes import ACTIONS
from recognition_demos import _videos  # this folder is on sys.path when run as a script

CLASSES = [ACTIONS.index(a) for a in PAPER_ORDER]
POOL_SEED = 5000


ROWS: list[dict] = []  # what _row printed, for the results file


def _row(name: str, values: list[float]) -> None:
    v = 100 * np.asarray(values)
    print(f"{name:<46} {v.mean():6.2f}%  sd {v.std():5.2f}   " + " ".join(f"{x:.0f}" for x in v), flush=True)
    ROWS.append({"name": name, "values": [float(x) for x in values]})


def _hmm(train: list, own: VideoSet, states: int) -> float:
    """The experiment's supervised baseline with ``states`` per action, learning ``train`` (single-action
    videos), tested on ``own``'s composites."""
    data = VideoSet(own.seed, list(train) + own.tests(), own.workdir)
    return run_baseline(data, RecognitionConfig(seed=own.seed), num_states=states)["mean_diagonal"]


def _ghdbn(demos: list[tuple[str, torch.Tensor]], test_sets, labelled: bool, refined: bool = False) -> list[float]:
    """Learn ``(action, features)`` demonstrations in order; mean diagonal on each test set. ``refined`` (with
    ``labelled``): each XH's chain then fitted again to its demonstrations (``refine``, the protocol's K)."""
    x = torch.cat([f for _, f in demos])
    mean, std = x.mean(0), x.std(0)
    model = GHDBN(obs_dim=x.shape[1], **DEFAULT_MODEL)
    names: list[str] = []
    ys, hs = [], []
    for a, f in demos:
        y = ((f - mean) / std).float()
        if labelled:
            if a not in names:
                names.append(a)
            model.learn(y, high_state=names.index(a))
            ys.append(y)
            hs.append(names.index(a))
        else:
            model.learn(y)
    if refined:
        model = refine(model, ys, hs, states=DEFAULT_STATES)
    mapping = [ACTIONS.index(a) for a in names] if labelled else None
    out = []
    for tests in test_sets:
        post = np.concatenate([model.filter(((v.features - mean) / std).float()).double().numpy() for v in tests])
        labels = np.concatenate([v.labels for v in tests])
        out.append(score(post, labels, CLASSES, list(ACTIONS), mapping=mapping)["mean_diagonal"])
    return out


class _GRU(torch.nn.Module):
    def __init__(self, dim: int, classes: int):
        super().__init__()
        self.rnn = torch.nn.GRU(dim, 64, num_layers=2, batch_first=True)
        self.out = torch.nn.Linear(64, classes)

    def forward(self, x):
        return self.out(self.rnn(x)[0])


def _gru(train_videos, test_sets, epochs: int, seed: int) -> list[float]:
    """Train on labelled composite videos; mean diagonal on each test set."""
    feats = [v.features.float() for v in train_videos]
    x = torch.cat(feats)
    mean, std = x.mean(0), x.std(0)
    pad = torch.nn.utils.rnn.pad_sequence
    X = pad([(f - mean) / std for f in feats], batch_first=True)
    Y = pad([torch.as_tensor(v.labels) for v in train_videos], batch_first=True, padding_value=-1)
    gen = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        net = _GRU(X.shape[-1], len(ACTIONS))
    opt = torch.optim.Adam(net.parameters(), 3e-3)
    for _ in range(epochs):
        perm = torch.randperm(len(X), generator=gen)
        for i in range(0, len(X), 64):
            b = perm[i:i + 64]
            loss = torch.nn.functional.cross_entropy(net(X[b]).reshape(-1, len(ACTIONS)), Y[b].reshape(-1),
                                                     ignore_index=-1)
            opt.zero_grad()
            loss.backward()
            opt.step()
    out = []
    with torch.no_grad():
        for tests in test_sets:
            post = []
            for v in tests:
                logits = net(((v.features.float() - mean) / std)[None])[0]
                p = torch.full_like(logits, -float("inf"))
                p[:, CLASSES] = logits[:, CLASSES]  # the scored actions only (no idle prediction)
                post.append(torch.softmax(p, -1).double().numpy())
            labels = np.concatenate([v.labels for v in tests])
            out.append(score(np.concatenate(post), labels, CLASSES, list(ACTIONS),
                             mapping=list(range(len(ACTIONS))))["mean_diagonal"])
    return out


def main() -> None:
    """Print one row per recogniser."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    ap.add_argument("--pool", type=int, default=40, help="further data sets the supervised references learn from")
    ap.add_argument("--states", type=int, nargs="+", default=[3, 5, 8], help="HMM states per action")
    ap.add_argument("--gru-epochs", type=int, default=150)
    ap.add_argument("--no-gru", action="store_true")
    ap.add_argument("--out", help="results file (default benchmarks/results/recognition_ceiling.json)")
    args = ap.parse_args()
    if args.pool < 1 or min(args.states) < 1 or args.gru_epochs < 1:
        ap.error("--pool, --states and --gru-epochs must be >= 1")
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    own = {s: _videos(s) for s in args.seeds}
    pool = [_videos(POOL_SEED + j) for j in range(args.pool)]
    print(f"tracked {len(own) + len(pool)} data sets in {time.perf_counter() - t0:.0f} s; "
          f"test: composites of seeds {args.seeds}", flush=True)
    _row("GHDBN, 3 demos/action (no labels; the protocol's default)",
         [recognise(own[s], RecognitionConfig(seed=s))["mean_diagonal"] for s in args.seeds])
    tests = [own[s].tests() for s in args.seeds]
    _row("GHDBN, labelled assignment, 3 demos/action",
         [_ghdbn([(v.action, v.features) for v in own[s].demos(PAPER_ORDER)], [own[s].tests()], True)[0]
          for s in args.seeds])
    _row("GHDBN, labelled assignment + refine, 3 demos/action",
         [_ghdbn([(v.action, v.features) for v in own[s].demos(PAPER_ORDER)], [own[s].tests()], True, True)[0]
          for s in args.seeds])
    singles = [v for d in pool for v in d.videos if v.single]
    ordered = [(a, v.features) for a in PAPER_ORDER for v in singles if v.action == a]
    n_pool = len(ordered) // len(PAPER_ORDER)
    _row(f"GHDBN, {n_pool} demos/action (no labels)", _ghdbn(ordered, tests, False))
    _row(f"GHDBN, labelled assignment, {n_pool} demos/action", _ghdbn(ordered, tests, True))
    _row(f"GHDBN, labelled assignment + refine, {n_pool} demos/action", _ghdbn(ordered, tests, True, True))
    if hmmlearn_available():
        for S in args.states:
            _row(f"hmmlearn {S} states, 3 demos/action", [_hmm(own[s].demos(PAPER_ORDER), own[s], S)
                                                          for s in args.seeds])
            _row(f"hmmlearn {S} states, {n_pool} demos/action", [_hmm(singles, own[s], S) for s in args.seeds])
    else:
        print("hmmlearn is not installed: the HMM rows are skipped")
    if not args.no_gru:
        composites = [v for d in pool for v in d.tests()]
        _row(f"GRU, {len(composites)} labelled composites", _gru(composites, tests, args.gru_epochs, 0))
    print(f"total {time.perf_counter() - t0:.0f} s")
    write_results("recognition_ceiling", {
        "seeds": args.seeds, "pool": args.pool, "pool_seeds": f"{POOL_SEED} + j", "states": args.states,
        "gru_epochs": None if args.no_gru else args.gru_epochs,
        "metric": "mean diagonal (fraction), per seed, in the order of seeds", "rows": ROWS,
    }, out=args.out)


if __name__ == "__main__":
    main()
