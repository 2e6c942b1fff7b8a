"""Particle filters of the GHDBN: bootstrap SMC (paper II-B, ref. [14]) and the Rao-Blackwellised
particle filter (ref. [15], Doucet, de Freitas, Murphy & Russell 2000), batched over streams.

Notation: B = streams, N = particles per stream, T = time, H = XH states, L = XL states,
K = most allowed successors of one XL state, D = features. Tensors are (B, N, ...); a plain-SMC
particle is one flat index z = h·L + l.

The flat step of the model (see :mod:`ghdbn_torch.inference.exact`) is

    P(h', l' | h, l) = (1 − e[h, l]) δ(h', h) A_h[l, l'] + e[h, l] B[h, h'] π_{h'}[l'],      (1)

i.e. EL ~ Bernoulli(e[h, l]); EL = 0: h' = h, l' ~ A_h[l, :]; EL = 1: h' ~ B[h, :], l' ~ π_{h'};
first frame h ~ P(XH_1), l ~ π_h. Observations y_t ~ N(μ_l, Σ_l).

**SMC** (``rao_blackwellised=False``): particles (h, l). With ``proposal="bootstrap"`` they are
drawn from (1) and the log-weights grow by log N(y_t | μ_l). With ``proposal="optimal"``
(default) they are drawn from the transition CPTs times the frame's likelihood,

    q(h', l' | h, l, y_t) ∝ P(h', l' | h, l) N(y_t | μ_{l'}),
    Z_n = Σ_{h', l'} P(h', l' | h_n, l_n) N(y_t | μ_{l'}),                                       (3)

(K stay successors and H switch targets per particle, a switch's l' ∝ π_{h'} b) and the weights
grow by log Z_n: a rare but well-explained transition (an ITM edge at the probability floor, an
XH switch) is proposed in proportion to its posterior, where the bootstrap can lose it for good.
P(XH_t | y_1:t) ≈ Σ_n w_n δ(h_n).

**RBPF** (``rao_blackwellised=True``): a particle carries h and the exact low-level filter
α_n(l) = P(XL_t = l | h-path_n, y_1:t). EL is integrated analytically: with
p_n = Σ_l α_n(l) e[h_n, l] and b(l) = N(y_t | μ_l), the options of the next step and their
predictive weights are

    stay:        w_n^0    = Σ_{l'} [Σ_l α_n(l) (1 − e[h_n, l]) A_{h_n}[l, l']] b(l'),
    switch → h': w_n^{h'} = p_n B[h_n, h'] Σ_{l'} π_{h'}[l'] b(l'),                          (2)

and the locally optimal proposal samples the option ∝ w_n^·, updates the weight by
Z_n = w_n^0 + Σ_{h'} w_n^{h'} (independent of the draw) and sets α_n to the stay prediction times
b, or to π_{h'} b, normalised. P(XH_t | y_1:t) ≈ Σ_n w_n (w_n^0 δ(h_n) + w_n^{·}) / Σ_n w_n Z_n,
the option integrated out as well. The first frame is the same with options h ∝ P(XH_1 = h)
Σ_l π_h[l] b(l), so its estimate is exact.

In both, log p(y_t | y_1:t−1) ≈ log Σ_n w_{t−1,n} × (increment), and the particles are resampled
(:mod:`ghdbn_torch.inference.resampling`) when the ESS falls under ``ess_threshold · N``. Randomness
only through the ``torch.Generator`` given (``generator=None``: a fresh one seeded by the OS, so two
runs differ); no autograd. Neither filter changes torch's intra-op threads unless asked
(``particle_filter(threads=1)``).

**Degenerate weights** (every particle of a stream impossible, which Gaussians reach only when the
densities underflow): ``on_degenerate="raise"`` raises ValueError; ``"recover"`` (default) warns,
redraws that stream's XL from the observation alone, l ∝ N(y_t | μ_l) (the RBPF sets α ∝ b), keeps
the XH of the particles, adds log((1/L) Σ_l b(l)) to the log-likelihood and counts the event in
``recoveries``. A frame impossible under every node raises ValueError in both modes. Never NaN.

**Implementation.** A frame costs a few dozen small tensor operations whatever N (at one stream
they, not the arithmetic, set the speed), so the work is arranged for few of them, in these modules:

* :mod:`.tables`: the CPTs compiled once per filter (:class:`ParticleTables`);
* :mod:`.frames`: everything a frame needs that depends only on its observation, computed for a block
  of frames at once (:func:`.frames.prepare_frames`): b and c, the optimal proposal's options of every
  flat state (their cumulative rows and log Z, so a particle's draw is one gather and one search),
  the RBPF's prediction matrix with b folded in and its restart rows; and each frame's uniforms (the
  resampling points' included), one row of a block drawn in one call (:class:`.frames.FrameUniforms`):
  a frame's row follows the previous frame's in the generator's sequence whatever the block, so the
  stream and the batch form agree, and a prefix of the frames gives the prefix of the result;
* :mod:`.proposals` (the SMC's step, both proposals) and :mod:`.rbpf` (the RBPF's), each returning a
  :class:`.weights.Step`: the new particles, the estimate and the increment;
* :mod:`.estimates`: :func:`particle_filter` (:mod:`.batch`) computes the estimates and log-likelihood
  increments of a block of frames together, after the block; the weights are normalised by one
  ``log_softmax``, the particles that switched XH (few) are found once and handled alone;
* :mod:`.stream`: :class:`ParticleFilterStream`, one frame at a time;
* :mod:`.low`: :class:`.low.LowParticles`, one set of XL particles along a fixed XH's chain (EM(η)'s
  particle E-step and the imitation's particle state filter);
* :mod:`.reference`: the same filters of one sequence written as the equations above, a plain loop
  over the frames (:func:`reference_smc`, :func:`reference_rbpf`), where a reader can start; the fast
  path is tested against them (same generator, same draws, the same result to float precision).
"""
from __future__ import annotations

from .batch import ParticleFilterResult, particle_filter
from .reference import reference_rbpf, reference_smc
from .stream import DEGENERATE_ACTIONS, PROPOSALS, ParticleFilterStream
from .tables import ParticleTables

__all__ = ["DEGENERATE_ACTIONS", "PROPOSALS", "ParticleFilterResult", "ParticleFilterStream", "ParticleTables",
           "particle_filter", "reference_rbpf", "reference_smc"]
