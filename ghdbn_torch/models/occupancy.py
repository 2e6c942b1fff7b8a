"""The ``"occupancy"`` growth criterion: Bayesian evidence of which XL states a demonstration uses.

The other criteria (:mod:`.growth`) tell XH apart by their transition rows. With a fine ITM and a
few demonstrations per action most rows have seen one visit or none, so they are close to their
prior in every XH, and a repeat of an action is often explained as well, or better, by another
XH (measured by ``benchmarks/growth_separation.py``: a repeat's own XH explained it best in 50-90%
of the oracle runs off our generator). What an action's demonstrations share far more reliably is
*where* they go: the XL states they occupy. This criterion decides growth on that alone.

**Model.** Each XH h has node-usage probabilities θ_h over the L XL states, with a symmetric
Dirichlet prior Dir(α/L, …, α/L) (α = ``occupancy_concentration``, in pseudo-frames: the prior
weighs as much as α frames spread evenly). The frames of a demonstration are scored as draws from
θ_h, each frame's state taken softly: r_t(l) = p(XL_t = l | y_t), the responsibilities of the
shared Gaussian nodes alone (no transitions), and c = Σ_t r_t are its soft counts. XH h's
evidence is n_h, the summed counts of the demonstrations assigned to it, so its posterior is
Dir(α/L + n_h). Which XH a demonstration belongs to has a Chinese-restaurant prior: an existing XH
with m_h demonstrations gets weight m_h, a new XH γ = ``crp_concentration``.

**Decision.** score_h = log m_h + log DM(c | α/L + n_h) and score_new = log γ + log DM(c | α/L),
with the Dirichlet-multinomial (Pólya) sequence probability

    log DM(c | a) = log Γ(Σa) − log Γ(Σa + Σc) + Σ_l [log Γ(a_l + c_l) − log Γ(a_l)],

the probability of the frames' states in their order, integrated over θ (for integer counts it is
the product of the sequential predictive probabilities (a_l + counts so far) / (Σa + frames so
far)). The demonstration grows a new XH iff score_new > max_h score_h and is otherwise assigned to
the argmax: a MAP step of the online (sequential) DP mixture over demonstrations. No constant is
in nats, per frame or in the features' units; α and γ are stated priors, the same on every data
set (α was chosen on tuning seeds 0-9 of the suite, reported on 100-119).

**Which states.** The demonstration is scored on the map as the ITM leaves it after taking the
demonstration in, so frames that found no node near sit on new nodes of their own, which every
existing XH predicts at its prior diluted by all its data: a repeat that strays counts a little
towards a new XH. Two alternatives were measured on tuning seeds 0-9 of the suite: scoring on the
nodes known before the demonstration (frames far from all of them are then charged to the nearest
node's XH, so a new action far from the map joins an old XH), and that plus one shared *novel*
category for the frames farther than ``e_max`` from every known node (which in 6-12 features
makes most frames novel and splits more). Neither gave a better adjusted Rand index on average
over the recorded sources.

**What it assumes.** Frames are exchangeable given the XH: the order and the dwelling of a
demonstration are ignored by this decision (not by the model, whose rows still learn them), so the
evidence is over-confident on long, slow demonstrations. The counts are soft, so Γ of non-integer
arguments is used; the formula is the same.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["OCCUPANCY_BUFFER", "demo_counts", "log_polya", "occupancy_scores"]

OCCUPANCY_BUFFER = "evidence_occupancy"  # (H, L) the summed soft counts n_h of each XH's demonstrations


def demo_counts(logb: Tensor) -> Tensor:
    """c = Σ_t p(XL_t = l | y_t): (L,) float64 soft counts from (T, L) emission log-densities."""
    return torch.softmax(logb.double(), dim=-1).sum(0)


def log_polya(counts: Tensor, prior: Tensor) -> Tensor:
    """log DM(c | a) of the module docstring, batched: ``counts`` (..., L), ``prior`` (..., L) > 0."""
    a_sum, c_sum = prior.sum(-1), counts.sum(-1)
    return (torch.lgamma(a_sum) - torch.lgamma(a_sum + c_sum)
            + (torch.lgamma(prior + counts) - torch.lgamma(prior)).sum(-1))


def occupancy_scores(counts: Tensor, evidence: Tensor, sizes: Tensor, concentration: float,
                     crp_concentration: float) -> Tensor:
    """Log posterior weights (up to one constant) of each existing XH and of a new one, (H + 1,).

    Args:
        counts: (L,) the demonstration's soft counts c (:func:`demo_counts`).
        evidence: (H, L) each XH's counts n_h.
        sizes: (H,) demonstrations per XH m_h (> 0).
        concentration: α, the Dirichlet prior's total pseudo-count.
        crp_concentration: γ.

    Returns:
        float64 ``[score_1, …, score_H, score_new]``; the last is the new XH's.
    """
    L = counts.shape[-1]
    c = counts.double()
    a0 = torch.full((L,), concentration / L, dtype=torch.float64, device=c.device)
    n = evidence.double().clamp_min(0.0)
    prior = torch.cat([a0 + n, a0[None]], 0)  # (H + 1, L)
    log_size = torch.cat([sizes.double().clamp_min(1e-300).log(),
                          torch.tensor([math.log(crp_concentration)], dtype=torch.float64, device=c.device)])
    return log_size + log_polya(c.expand_as(prior), prior)
