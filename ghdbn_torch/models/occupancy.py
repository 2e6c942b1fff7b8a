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

**The ``"markov"`` criterion** scores the order as well: the demonstration's XL path as a Markov chain
with a Dirichlet row per XL state, self-transitions included, so dwelling on a node for many frames
is one entry and a run of self-moves (whose probability the row learns), not many independent draws.
Its soft two-slice counts are M = Σ_t r_{t−1} r_tᵀ (the shared nodes' responsibilities, no
transitions), and XH h keeps N_h, the summed M of its demonstrations. Row k of XH h has the prior
Dir(α θ̄_h), centred on the XH's occupancy θ̄_h = (α/L + n_h) / (α + Σn_h) (a fresh XH: uniform), so a
row an XH has never left is predicted by where the XH goes. The evidence is

    log p(path | h) = log DM(r_1 | α/L + n_h) + Σ_k log DM(M_k | α θ̄_h + N_h,k),

the first frame's state under the occupancy evidence, then each row's Pólya probability (exact for a
hard path given θ̄_h: the product of the sequential predictives (α θ̄_h(l) + moves k→l so far) /
(α + moves out of k so far)); the CRP prior and the decision are as above. θ̄_h is plugged in (an
empirical-Bayes centre), not integrated.

**Revisable decisions** (:func:`revise_assignment`, used by
:func:`~ghdbn_torch.models.learning.map_first_structure` with ``revise=True``): the sequential MAP
steps decide each demonstration on the ones before it. Once all are learned, the partition is moved
uphill in the joint evidence of all of them (:func:`partition_log_evidence`, the same model: CRP prior
times each block's Pólya evidence) by single reassignments and merges.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["MOVES_BUFFER", "OCCUPANCY_BUFFER", "crp_log_prior", "demo_counts", "demo_moves", "log_polya",
           "markov_scores", "occupancy_scores", "partition_log_evidence", "revise_assignment"]

OCCUPANCY_BUFFER = "evidence_occupancy"  # (H, L) the summed soft counts n_h of each XH's demonstrations
MOVES_BUFFER = "evidence_moves"  # (H, L, L) the summed soft two-slice counts N_h of each XH's demonstrations


def demo_counts(logb: Tensor) -> Tensor:
    """c = Σ_t p(XL_t = l | y_t): (L,) float64 soft counts from (T, L) emission log-densities."""
    return torch.softmax(logb.double(), dim=-1).sum(0)


def log_polya(counts: Tensor, prior: Tensor) -> Tensor:
    """log DM(c | a) of the module docstring, batched: ``counts`` (..., L), ``prior`` (..., L) > 0."""
    a_sum, c_sum = prior.sum(-1), counts.sum(-1)
    return (torch.lgamma(a_sum) - torch.lgamma(a_sum + c_sum)
            + (torch.lgamma(prior + counts) - torch.lgamma(prior)).sum(-1))


def crp_log_prior(sizes: Tensor, crp_concentration: float) -> Tensor:
    """The Chinese-restaurant prior of a demonstration's XH, (H + 1,) float64 up to one constant: log m_h for each
    existing XH (``sizes`` (H,), demonstrations per XH), log γ for a new one (the last)."""
    s = sizes.double()
    return torch.cat([s.clamp_min(1e-300).log(), s.new_tensor([math.log(crp_concentration)])])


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
    return crp_log_prior(sizes, crp_concentration) + log_polya(c.expand_as(prior), prior)



def demo_moves(logb: Tensor) -> Tensor:
    """M = Σ_{t≥2} ξ_t: (L, L) float64 soft two-slice counts from (T, L) emission log-densities.

    ξ_t(k, l) = r_{t−1}(k) r_t(l), the two-slice posterior of the shared nodes alone (no transitions).
    """
    r = torch.softmax(logb.double(), dim=-1)
    return r[:-1].T @ r[1:]


def markov_scores(first: Tensor, moves: Tensor, evidence: Tensor, moves_evidence: Tensor, sizes: Tensor,
                  concentration: float, crp_concentration: float) -> Tensor:
    """Log posterior weights (up to one constant) of each existing XH and of a new one under the Markov-chain
    evidence, (H + 1,): ``first`` (L,) r_1, ``moves`` (L, L) M (:func:`demo_moves`), ``evidence`` (H, L) n_h,
    ``moves_evidence`` (H, L, L) N_h, ``sizes`` (H,) m_h, α and γ; float64, the new XH's last."""
    L = first.shape[-1]
    a0 = torch.full((L,), concentration / L, dtype=torch.float64, device=first.device)
    n = torch.cat([evidence.double().clamp_min(0.0), a0.new_zeros(1, L)], 0)  # (H + 1, L), the fresh XH's none
    N = torch.cat([moves_evidence.double().clamp_min(0.0), a0.new_zeros(1, L, L)], 0)
    occ = a0 + n
    centre = occ / occ.sum(-1, keepdim=True)  # θ̄_h
    log_first = log_polya(first.double().expand_as(occ), occ)
    rows = concentration * centre[:, None, :] + N  # (H + 1, L, L): row k's Dirichlet
    log_rows = log_polya(moves.double().expand_as(rows), rows).sum(-1)
    return crp_log_prior(sizes, crp_concentration) + log_first + log_rows


def partition_log_evidence(counts: Tensor, assignment: list[int], concentration: float,
                           crp_concentration: float) -> float:
    """log p(z, c_1..N) of a whole partition z of N demonstrations under the model of the module docstring.

    The Chinese-restaurant (Ewens) prior of the partition, K log γ + Σ_k log Γ(m_k) + log Γ(γ) − log Γ(γ + N),
    times each block's Pólya evidence of all its frames, log DM(Σ_{i∈k} c_i | α/L): what the sequential
    decisions approximate one demonstration at a time. ``counts`` (N, L), ``assignment`` N block labels.
    """
    c = counts.double()
    N, L = c.shape
    if len(assignment) != N:
        raise ValueError(f"{len(assignment)} labels for {N} demonstrations")
    a0 = torch.full((L,), concentration / L, dtype=torch.float64, device=c.device)
    g = crp_concentration
    total = math.lgamma(g) - math.lgamma(g + N)
    for k in sorted(set(assignment)):
        idx = [i for i, z in enumerate(assignment) if z == k]
        total += math.log(g) + math.lgamma(len(idx)) + float(log_polya(c[idx].sum(0), a0))
    return total


def revise_assignment(counts: Tensor, assignment: list[int], concentration: float, crp_concentration: float,
                      births: bool = False, max_sweeps: int = 100) -> list[int]:
    """Revisable decisions: the partition the sequential decisions reached, moved uphill in
    :func:`partition_log_evidence` until no move raises it (iterated conditional modes, with merges).

    Each sweep takes every demonstration out in turn and puts it back where its collapsed conditional,
    p(z_i = k | z_−i, c) ∝ m_k,−i DM(c_i | α/L + n_k,−i) and γ DM(c_i | α/L) for a new block (exactly
    :func:`occupancy_scores` on the others' counts), is largest (its own block on a tie); then merges the
    pair of blocks whose merge raises the evidence most, if any does. Every move raises p(z, c), so it ends.
    Hughes, Stephenson & Sudderth (NIPS 2015) keep per-sequence statistics for the same purpose: a decision
    taken on one demonstration, before the later ones were seen, can be undone on the evidence of all.

    With ``births=False`` (the default) a demonstration moves only into a block that others hold (or
    stays where it is): the births are the sequential decisions', the revision reassigns and merges.
    ``births=True`` also lets it open a block of its own; on the tuning seeds of the robustness suite
    that split further on the sources that already over-split (the evidence taken on the learned
    covariances is sharper, and frames are counted as exchangeable).

    Returns the labels renumbered by first appearance.
    """
    c = counts.double()
    N = c.shape[0]
    z = list(assignment)
    if len(z) != N:
        raise ValueError(f"{len(z)} labels for {N} demonstrations")
    for _ in range(max_sweeps):
        changed = False
        for i in range(N):
            others = [j for j in range(N) if j != i]
            blocks = sorted({z[j] for j in others})
            if not blocks:
                break
            sums = torch.stack([c[[j for j in others if z[j] == k]].sum(0) for k in blocks])
            sizes = torch.tensor([sum(1 for j in others if z[j] == k) for k in blocks], dtype=torch.float64)
            w = occupancy_scores(c[i], sums, sizes, concentration, crp_concentration)
            own = blocks.index(z[i]) if z[i] in blocks else len(blocks)
            if not births and own < len(blocks):
                w = w[:-1]
            best = int(w.argmax())
            if float(w[best]) > float(w[own]) + 1e-9:
                z[i] = blocks[best] if best < len(blocks) else max(z) + 1
                changed = True
        now = partition_log_evidence(c, z, concentration, crp_concentration)
        merged, gain = None, 1e-9
        blocks = sorted(set(z))
        for x in range(len(blocks)):
            for y in range(x + 1, len(blocks)):
                cand = [blocks[x] if v == blocks[y] else v for v in z]
                d = partition_log_evidence(c, cand, concentration, crp_concentration) - now
                if d > gain:
                    merged, gain = cand, d
        if merged is not None:
            z, changed = merged, True
        if not changed:
            break
    order: dict[int, int] = {}
    return [order.setdefault(v, len(order)) for v in z]
