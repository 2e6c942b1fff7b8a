"""Supervised baseline: one hmmlearn Gaussian HMM per action, filtered online like the GHDBN.

Notation: C = classes (actions), S = hidden states per class, K = C·S, T = frames, D = features.

Training (labels used): the training demonstrations of each action fit one
``hmmlearn.hmm.GaussianHMM`` with S states (diagonal covariances, fixed seed). Recognition
(the same scoring as the GHDBN): the C HMMs become one switching HMM over K states, where from
each state the chain either stays in its class, following that class's transition matrix, or with
probability ``switch`` leaves to another class's start distribution (chosen uniformly); an
online forward filter gives P(class_t | y_1:t) = sum over that class's states, and each frame is
classified by the argmax. hmmlearn is an optional dependency (``pip install hmmlearn``).
"""
from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

__all__ = ["HMMBaseline", "hmmlearn_available"]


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
                 min_covar: float = 0.05):
        if num_states < 1 or not (0 < switch < 1):
            raise ValueError(f"need num_states >= 1 and 0 < switch < 1, got {num_states}, {switch}")
        self.num_states, self.switch, self.seed, self.n_iter = num_states, switch, seed, n_iter
        self.min_covar = min_covar
        self.classes: list[int] = []

    def fit(self, demos: dict[int, list[np.ndarray]]) -> "HMMBaseline":
        """Fit one HMM per class from its labelled ``(T, D)`` demonstrations."""
        import logging

        from hmmlearn.hmm import GaussianHMM

        logging.getLogger("hmmlearn").setLevel(logging.ERROR)
        self.classes = sorted(demos)
        self.models = []
        for c in self.classes:
            x = np.concatenate(demos[c])
            n = min(self.num_states, max(1, len(x) // 10))
            self.models.append(self._fit_one(GaussianHMM, x, [len(d) for d in demos[c]], n))
        self._compile()
        return self

    def _fit_one(self, GaussianHMM, x: np.ndarray, lengths: list[int], n: int):
        """Baum-Welch from a few initialisations, then with fewer states, until the fit is finite.

        hmmlearn's EM can end in NaN (a state that loses all its mass); the baseline must not
        score a class that way, so a failed fit is retried (seeds ``seed``, ``seed + 1``, ...),
        and a single Gaussian state, fitted in closed form, is the last resort."""
        for k in range(n, 0, -1):
            for attempt in range(3):
                m = GaussianHMM(n_components=k, covariance_type="diag", n_iter=self.n_iter,
                                random_state=self.seed + attempt, min_covar=self.min_covar)
                with np.errstate(divide="ignore", invalid="ignore"):
                    m.fit(x, lengths)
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
        self.vars = np.maximum(np.concatenate([np.stack([np.diag(c) for c in m.covars_]) for m in self.models]),
                               self.min_covar)

    def _log_emission(self, x: np.ndarray) -> np.ndarray:
        d = x[:, None, :] - self.means[None]
        return -0.5 * ((d * d) / self.vars + np.log(2 * np.pi * self.vars)).sum(-1)

    def filter(self, x: np.ndarray) -> np.ndarray:
        """``(T, D)`` -> ``(T, C)`` P(class_t | y_1:t), online forward filtering."""
        logb = self._log_emission(np.asarray(x, dtype=float))
        T, K = logb.shape
        out = np.empty((T, len(self.models)))
        alpha = self.log_start + logb[0]
        for t in range(T):
            if t:
                alpha = logsumexp(alpha[:, None] + self.log_trans, axis=0) + logb[t]
            alpha = alpha - logsumexp(alpha)
            p = np.exp(alpha)
            out[t] = np.bincount(self.class_of, weights=p, minlength=len(self.models))
        return out
