"""Supervised baseline: one hmmlearn Gaussian HMM per action, filtered online like the GHDBN.

Notation: C = classes (actions), S = hidden states per class, K = C·S, T = frames, D = features.

Training (labels used): the training demonstrations of each action fit one
``hmmlearn.hmm.GaussianHMM`` with S states (diagonal or full covariances, fixed seed). Recognition
(the same scoring as the GHDBN): the C HMMs become one switching HMM over K states, where from
each state the chain either stays in its class, following that class's transition matrix, or with
probability ``switch`` leaves to another class's start distribution (chosen uniformly); an
online forward filter gives P(class_t | y_1:t) = sum over that class's states, and each frame is
classified by the argmax. hmmlearn is an optional dependency (``pip install hmmlearn``).

Tuning (:func:`tune_baseline`, training data only): the covariance type, S and the switch
probability are chosen by leave-one-demonstration-out cross-validation on the training set. Fold
k holds out the k-th demonstration of every action, fits the HMMs on the rest, chains the held-out
demonstrations into activities (a few seeded orders) and scores them frame by frame with the same
filter and the same mean diagonal as the test; the setting with the best mean over folds wins
(ties: fewer states, then diagonal, then the smaller switch), and is refitted on every
demonstration. No test frame is seen.
"""
from __future__ import annotations

import numpy as np

from .._extras import require

__all__ = ["HMMBaseline", "TUNING_GRID", "hmmlearn_available", "tune_baseline"]


def hmmlearn_available() -> bool:
    """hmmlearn can be imported."""
    try:
        import hmmlearn.hmm  # noqa: F401
    except ImportError:
        return False
    return True


def _finite(m) -> bool:
    """Every fitted parameter of an hmmlearn model is finite."""
    return all(np.isfinite(a).all() for a in (m.startprob_, m.transmat_, m.means_, m.covars_))


class HMMBaseline:
    """Per-class Gaussian HMMs combined into one online switching classifier.

    Args:
        num_states: S, hidden states per class.
        switch: per-frame probability of leaving the current class.
        seed: random state for hmmlearn's initialisation.
        n_iter: Baum-Welch iterations.
        min_covar: floor of the diagonal variances (standardised units), as the GHDBN's variances
            are floored: a class whose training frames are constant in one feature would otherwise
            get a near-zero variance there and reject every test frame that is not.
    """

    def __init__(self, num_states: int = 3, switch: float = 0.05, seed: int = 0, n_iter: int = 50,
                 min_covar: float = 0.05, covariance_type: str = "diag"):
        if num_states < 1 or not (0 < switch < 1):
            raise ValueError(f"need num_states >= 1 and 0 < switch < 1, got {num_states}, {switch}")
        if covariance_type not in ("diag", "full"):
            raise ValueError(f"covariance_type must be 'diag' or 'full', got {covariance_type!r}")
        self.num_states, self.switch, self.seed, self.n_iter = num_states, switch, seed, n_iter
        self.min_covar, self.covariance_type = min_covar, covariance_type
        self.classes: list[int] = []
        self.tuning: dict | None = None

    def settings(self) -> dict:
        """The settings it runs with (JSON-ready)."""
        return {"states_per_class": self.num_states, "switch": self.switch, "covariance_type": self.covariance_type,
                "min_covar": self.min_covar, "n_iter": self.n_iter, "labels": "used (supervised)"}

    def fit(self, demos: dict[int, list[np.ndarray]]) -> "HMMBaseline":
        """Fit one HMM per class from its labelled ``(T, D)`` demonstrations."""
        import logging

        GaussianHMM = require("hmmlearn.hmm", "the supervised baseline").GaussianHMM
        threadpool_limits = require("threadpoolctl", "the supervised baseline").threadpool_limits  # scikit-learn's

        self.classes = sorted(demos)
        self.models = []
        log = logging.getLogger("hmmlearn")
        level = log.level
        log.setLevel(logging.ERROR)  # hmmlearn warns of every non-monotone step; restored below
        try:
            # one BLAS/OpenMP thread for these tiny fits: on a busy 2-core machine the threaded
            # 3x3 solves and k-means stall, 15x slower (measured); the caller's limits are restored
            with threadpool_limits(1):
                for c in self.classes:
                    x = np.concatenate(demos[c])
                    n = min(self.num_states, max(1, len(x) // 10))
                    self.models.append(self._fit_one(GaussianHMM, x, [len(d) for d in demos[c]], n))
        finally:
            log.setLevel(level)
        self._compile()
        return self

    def _fit_one(self, GaussianHMM, x: np.ndarray, lengths: list[int], n: int):
        """Baum-Welch from a few initialisations, then with fewer states, until the fit is finite.

        hmmlearn's EM can end in NaN (a state that loses all its mass) or, with full covariances,
        in a singular one; the baseline must not score a class that way, so a failed fit is retried
        (seeds ``seed``, ``seed + 1``, ...),
        and a single Gaussian state, fitted in closed form, is the last resort."""
        for k in range(n, 0, -1):
            for attempt in range(3):
                m = GaussianHMM(n_components=k, covariance_type=self.covariance_type, n_iter=self.n_iter,
                                random_state=self.seed + attempt, min_covar=self.min_covar)
                with np.errstate(divide="ignore", invalid="ignore"):
                    try:
                        m.fit(x, lengths)
                    except (ValueError, np.linalg.LinAlgError):  # a full covariance gone singular
                        continue
                if _finite(m):
                    return m
        m = GaussianHMM(n_components=1, covariance_type="diag", init_params="", params="")
        m.n_features = x.shape[1]
        m.startprob_, m.transmat_ = np.ones(1), np.ones((1, 1))
        m.means_, m.covars_ = x.mean(0, keepdims=True), np.maximum(x.var(0), self.min_covar)[None]
        return m

    def _compile(self) -> None:
        sizes = [m.n_components for m in self.models]
        K, C = sum(sizes), len(sizes)
        self.class_of = np.repeat(np.arange(C), sizes)
        start = np.concatenate([m.startprob_ for m in self.models]) / C
        trans = np.zeros((K, K))
        offs = np.r_[0, np.cumsum(sizes)]
        for i, m in enumerate(self.models):
            a, b = offs[i], offs[i + 1]
            own = m.transmat_.copy()
            dead = own.sum(1) <= 0  # a state never left in training: a self-loop
            own[dead] = np.eye(len(own))[dead]
            trans[a:b, a:b] = (1 - self.switch) * own
            for j, n in enumerate(self.models):
                if j != i and C > 1:
                    trans[a:b, offs[j]:offs[j + 1]] = self.switch / (C - 1) * n.startprob_[None]
        if C == 1:
            trans = trans / trans.sum(1, keepdims=True)
        self.log_start = np.log(np.maximum(start, 1e-300))
        self.log_trans = np.log(np.maximum(trans, 1e-300))
        self.means = np.concatenate([m.means_ for m in self.models])
        # hmmlearn's covars_ is (S, D, D) for every type; eigenvalues kept in [min_covar, 1e4] (the
        # data are standardised): a class constant in one feature, or a state that caught a single
        # outlier, keeps a proper density
        covs = np.concatenate([np.asarray(m.covars_) for m in self.models])
        lam, vec = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
        covs = (vec * np.clip(lam, self.min_covar, 1e4)[:, None, :]) @ np.swapaxes(vec, 1, 2)
        covs = 0.5 * (covs + np.swapaxes(covs, 1, 2))
        self.chol = np.linalg.cholesky(covs)
        self.log_norm = -np.log(np.diagonal(self.chol, axis1=1, axis2=2)).sum(-1) - 0.5 * covs.shape[-1] * np.log(
            2 * np.pi)

    def _log_emission(self, x: np.ndarray) -> np.ndarray:
        """``(T, K)`` log N(x_t; μ_k, Σ_k), on centred values through the Cholesky factor."""
        d = x[None, :, :] - self.means[:, None, :]  # (K, T, D)
        z = np.linalg.solve(self.chol[:, None], d[..., None])[..., 0]
        return (self.log_norm[:, None] - 0.5 * (z * z).sum(-1)).T

    def filter(self, x: np.ndarray) -> np.ndarray:
        """``(T, D)`` -> ``(T, C)`` P(class_t | y_1:t), online forward filtering.

        Scaled messages in probability space (each frame's emissions divided by their largest),
        with a log-space step for a frame where every state's prediction underflows."""
        logb = self._log_emission(np.asarray(x, dtype=float))
        T, K = logb.shape
        b = np.exp(logb - logb.max(1, keepdims=True))
        trans = np.exp(self.log_trans)
        out = np.empty((T, len(self.models)))
        prev = None  # the last normalised message
        for t in range(T):
            alpha = (np.exp(self.log_start) if prev is None else prev @ trans) * b[t]
            z = alpha.sum()
            if not z > 1e-250:  # every likely state underflowed: this frame in log space
                pred = self.log_start if prev is None else require("scipy.special", "the baseline").logsumexp(
                    np.log(np.maximum(prev, 1e-300))[:, None] + self.log_trans, axis=0)
                la = pred + logb[t]
                alpha = np.exp(la - la.max())
                z = alpha.sum()
            prev = alpha / z
            out[t] = np.bincount(self.class_of, weights=prev, minlength=len(self.models))
        return out


# the baseline's search space: covariance type, states per class, switch probability per frame
TUNING_GRID: dict = {"covariance_types": ("diag", "full"), "states": tuple(range(2, 9)),
                     "switches": (0.01, 0.03, 0.1)}


def _chains(held: list[tuple[np.ndarray, int]], rng: np.random.Generator, orders: int):
    """``orders`` activities chaining the held-out demonstrations, each in a seeded order."""
    for _ in range(orders):
        idx = rng.permutation(len(held))
        yield np.concatenate([held[i][0] for i in idx]), np.concatenate([np.full(len(held[i][0]), held[i][1])
                                                                         for i in idx])


def _mean_diagonal(post: np.ndarray, labels: np.ndarray, classes: list[int]) -> float:
    pred = np.asarray(classes)[post.argmax(1)]
    return float(np.mean([np.mean(pred[labels == c] == c) for c in classes if (labels == c).any()]))


def tune_baseline(demos: list[np.ndarray], labels: list[int], *, seed: int = 0, covariance_types=None,
                  states=None, switches=None, orders: int = 3, max_folds: int = 3, n_iter: int = 50,
                  min_covar: float = 0.05) -> HMMBaseline:
    """The supervised baseline with its settings chosen on the training demonstrations only.

    Leave-one-demonstration-out (see the module docstring): fold k holds out the k-th demonstration
    of every action that has more than one. With one demonstration per action there is nothing to
    hold out, and the grid is scored in-sample (said in ``tuning["validation"]``).

    Args:
        demos: ``(T, D)`` training demonstrations (standardised units).
        labels: the action of each.
        seed: hmmlearn's random state, and the order of the validation chains.
        covariance_types, states, switches: the grid (default :data:`TUNING_GRID`).
        orders: validation activities per fold, each chaining the held-out demonstrations in a
            seeded order.
        max_folds: at most this many folds (the first demonstrations of each action are held out).

    Returns:
        An :class:`HMMBaseline` fitted on every demonstration with the chosen settings; its
        ``tuning`` holds the grid's cross-validated scores and the choice.
    """
    if len(demos) != len(labels) or not demos:
        raise ValueError(f"need one label per demonstration, got {len(labels)} for {len(demos)}")
    cov_types = tuple(covariance_types or TUNING_GRID["covariance_types"])
    states = tuple(states or TUNING_GRID["states"])
    switches = tuple(switches or TUNING_GRID["switches"])
    by_class: dict[int, list[np.ndarray]] = {}
    for x, c in zip(demos, labels):
        by_class.setdefault(int(c), []).append(np.asarray(x, dtype=float))
    folds = min(max(len(v) for v in by_class.values()), max_folds)
    in_sample = folds < 2
    scores: dict[tuple, list[float]] = {}
    rng = np.random.default_rng(seed)
    for k in range(1 if in_sample else folds):
        held = [(v[k], c) for c, v in by_class.items() if len(v) > 1 and k < len(v)]
        fit = {c: [x for i, x in enumerate(v) if in_sample or len(v) == 1 or i != k] for c, v in by_class.items()}
        if in_sample:
            held = [(x, c) for c, v in by_class.items() for x in v]
        if len({c for _, c in held}) < 2:
            continue  # a chain of one action cannot test switching
        chains = list(_chains(held, rng, orders))
        for cov in cov_types:
            for S in states:
                b = HMMBaseline(num_states=S, seed=seed, n_iter=n_iter, min_covar=min_covar, covariance_type=cov)
                b.fit(fit)
                for sw in switches:
                    b.switch = sw
                    b._compile()
                    acc = [_mean_diagonal(b.filter(x), y, b.classes) for x, y in chains]
                    scores.setdefault((cov, S, sw), []).append(float(np.mean(acc)))
    if not scores:  # a single action: nothing to switch between
        best = (cov_types[0], states[0], switches[0])
    else:
        rank = {k: (np.mean(v), -k[1], -cov_types.index(k[0]), -k[2]) for k, v in scores.items()}
        best = max(rank, key=rank.get)
    b = HMMBaseline(num_states=best[1], switch=best[2], seed=seed, n_iter=n_iter, min_covar=min_covar,
                    covariance_type=best[0])
    b.fit(by_class)
    b.tuning = {"validation": "in-sample (one demonstration per action)" if in_sample else
                f"leave-one-demonstration-out, {folds} folds, {orders} chained orders each",
                "chosen": {"covariance_type": best[0], "states_per_class": best[1], "switch": best[2]},
                "cv_mean_diagonal": None if not scores else float(np.mean(scores[best])),
                "grid": [{"covariance_type": k[0], "states_per_class": k[1], "switch": k[2],
                          "cv_mean_diagonal": float(np.mean(v))} for k, v in sorted(scores.items())]}
    return b
