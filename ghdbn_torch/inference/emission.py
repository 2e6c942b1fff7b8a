"""Gaussian observation model of Y given XL: one full-covariance Gaussian per ITM node.

Notation: L = XL states, D = features, N = any number of observations (batch and time folded),
G = groups of nearby nodes.

The node Gaussians live in the model's standardised units z = (y − loc) / scale (per feature);
observations come in the user's units y. With S = diag(scale),

    log N(y | loc + S μ_l, S Σ_l S) = log N(z | μ_l, Σ_l) − Σ_d log scale_d,

so the density returned is the density of y, in the user's units, while every number that meets
a Cholesky factor is in standardised units.

**No cancellation far from the origin.** The quadratic form is expanded about a reference point
c_g near the nodes, never about the origin. With P_l = Σ_l⁻¹ = C_l⁻ᵀ C_l⁻¹, d = z − c_g and
m_l = μ_l − c_g,

    (z − μ_l)ᵀ P_l (z − μ_l) = vec(d dᵀ)·vec(P_l) − 2 dᵀ P_l m_l + ‖C_l⁻¹ m_l‖²,

two matrix products per group, (N, D²)(D², L_g) and (N, D)(D, L_g), as fast as the plain
expansion. ``z − c_g`` is formed in float64 from the observations as they came (converted
exactly), so where the data lie costs nothing (the expansion about the origin was 0.97 nats wrong
at an offset of 1e3 in float32, 206 at 1e4). What remains is the rounding of the products, about
ε (‖d‖_P + ‖m_l‖_P)², ε the dtype's epsilon, for the nodes near a frame: set by how far, in its
own deviations, a node lies from its group's reference. One group, about a central node, keeps
that under ``MAX_ERROR`` nats for a map over standardised features; a map that spans many more
deviations (raw units without scaling) is split into groups of nearby nodes (farthest-point
centres) until every node is within reach of its group's reference, at one pair of products per
group. Nodes far from a frame carry an error small beside their own distance.

**How far a frame may lie.** The squared distance of a frame is formed in the model's dtype, so a
frame too many deviations from the nodes overflows it (float32 holds squares up to about 3e38):
:func:`max_standardised` gives the largest |z| the public boundary accepts, sqrt(finfo.max) / 2²⁴
(about 1.1e12 for float32, 8e146 for float64). Below it a frame's distance, times a precision of
up to 1e4 and summed over D ≤ 100 features and 10⁷ frames, stays finite; the model refuses frames
beyond it (:func:`ghdbn_torch.models.validation.check_range`). What reaches :meth:`GaussianEmission.log_prob`
anyway is clamped to a finite, very small density.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["GaussianEmission", "MAX_ERROR", "max_standardised"]

MAX_ERROR = 1e-3  # nats: bound on the rounding of a near node's log-density that sets the groups
_NEAR = 6.0  # deviations between a frame and the nodes that matter to it, in that bound
_MIN_GROUP = 8  # nodes per group at least, on average: G <= ceil(L / _MIN_GROUP)


def max_standardised(dtype: torch.dtype) -> float:
    """The largest |z| (standardised units) of a frame the model takes in ``dtype``: sqrt(finfo.max) / 2²⁴."""
    return math.sqrt(torch.finfo(dtype).max) / 2.0 ** 24


def _groups(mu: Tensor, cinv: Tensor, reach: float) -> list[tuple[Tensor, int]]:
    """Groups of nearby nodes, each with its reference node: [(indices, reference index)].

    Farthest-point centres (each new centre the node farthest from the chosen ones), every node
    joined to its nearest centre, doubling the number of centres until every node is within
    ``reach`` of its centre in its own deviations, ‖C_l⁻¹ (μ_l − c)‖ (or G reaches its cap).

    Args:
        mu: (L, D) float64 means.
        cinv: (L, D, D) float64 C_l⁻¹.
        reach: the largest ‖C_l⁻¹ (μ_l − c)‖ wanted.
    """
    L = mu.shape[0]
    centres = [int(torch.linalg.vector_norm(mu - mu.mean(0), dim=-1).argmin())]  # the most central node
    dist = torch.linalg.vector_norm(mu - mu[centres[0]], dim=-1)
    cap = max(1, math.ceil(L / _MIN_GROUP))
    while True:
        owner = torch.cdist(mu, mu[centres]).argmin(-1)
        r = torch.linalg.vector_norm((cinv @ (mu - mu[centres][owner])[:, :, None])[:, :, 0], dim=-1)
        if float(r.max()) <= reach or len(centres) >= cap:
            break
        for _ in range(min(len(centres), cap - len(centres))):
            nxt = int(dist.argmax())
            centres.append(nxt)
            dist = torch.minimum(dist, torch.linalg.vector_norm(mu - mu[nxt], dim=-1))
    return [(torch.nonzero(owner == g).flatten(), c) for g, c in enumerate(centres) if bool((owner == g).any())]


class GaussianEmission:
    """log N(y | node l) for every node l, compiled once from the node Gaussians and the feature scaling.

    Args:
        means: (L, D) μ_l, in standardised units.
        covariances: (L, D, D) Σ_l, in standardised units (positive definite).
        loc, scale: (D,) the feature scaling z = (y − loc) / scale; None for none (0 and 1).

    Attributes:
        means: (L, D) the node means in the user's units, loc + scale ⊙ μ_l.
        precision: (L, D, D) Σ⁻¹ in the user's units, S⁻¹ Σ_l⁻¹ S⁻¹.
        log_norm: (L,) the normalising constants, in the user's units.
        groups: G, the groups of the expansion.
        loc, scale: (D,) float64, the feature scaling (zeros and ones for none).
    """

    def __init__(self, means: Tensor, covariances: Tensor, loc: Tensor | None = None, scale: Tensor | None = None):
        L, D = means.shape
        dtype, dev = means.dtype, means.device
        f64 = dict(dtype=torch.float64, device=dev)
        loc = torch.zeros(D, **f64) if loc is None else loc.to(**f64)
        scale = torch.ones(D, **f64) if scale is None else scale.to(**f64)
        chol = torch.linalg.cholesky(covariances.to(torch.float64))  # a non-PD Σ raises here
        cinv = torch.linalg.solve_triangular(chol, torch.eye(D, **f64).expand_as(chol), upper=False)  # C⁻¹
        prec = cinv.transpose(-1, -2) @ cinv  # Σ⁻¹ = C⁻ᵀ C⁻¹, standardised units
        mu = means.to(torch.float64)
        self._loc, self._inv_scale, self._scale, self._prec = loc, 1.0 / scale, scale, prec
        self.loc, self.scale = loc, scale
        self.means = (loc + scale * mu).to(dtype)
        log_norm = (-torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1) - 0.5 * D * math.log(2 * math.pi)
                    - torch.log(scale).sum())
        self.log_norm = log_norm.to(dtype)
        reach = max(0.5 * (math.sqrt(MAX_ERROR / torch.finfo(dtype).eps) - _NEAR), 1.0)
        groups = _groups(mu, cinv, reach) if L else [(torch.arange(0, device=dev), 0)]
        self.groups = len(groups)
        self.parts = []
        for idx, c in groups:
            m = mu[idx] - mu[c] if L else mu  # (L_g, D)
            p = prec[idx]
            r = (cinv[idx] @ m[:, :, None])[:, :, 0]  # C⁻¹ m
            self.parts.append((
                loc + scale * (mu[c] if L else torch.zeros(D, **f64)),  # c_g in the user's units, float64
                p.reshape(-1, D * D).T.to(dtype).contiguous(),  # (D², L_g) vec(P_l)
                (-2.0 * (p @ m[:, :, None])[:, :, 0]).T.to(dtype).contiguous(),  # (D, L_g) −2 P_l m_l
                (r * r).sum(-1).to(dtype),  # (L_g,) ‖C⁻¹ m_l‖²
            ))
        self.order = torch.argsort(torch.cat([idx for idx, _ in groups])) if len(groups) > 1 else None
        # every group's two products as one, for a live frame: features [vec(d_g d_gᵀ) for g, d_g for g] of
        # width G (D² + D) times a block matrix whose columns are the nodes in their own order
        G = len(self.parts)
        stack = torch.zeros(G * (D * D + D), L, dtype=dtype, device=dev)
        const = torch.zeros(L, dtype=dtype, device=dev)
        for g, ((idx, _), (_, quad, lin, c)) in enumerate(zip(groups, self.parts)):
            stack[g * D * D:(g + 1) * D * D, idx] = quad
            stack[G * D * D + g * D:G * D * D + (g + 1) * D, idx] = lin
            const[idx] = c
        self._refs = torch.stack([ref for ref, _, _, _ in self.parts])  # (G, D) float64, user units
        # the whitened form for the compiled loops (:mod:`._scan`): the means in the user's units and W_l = C_l⁻¹ S⁻¹
        self._node_tables = (loc + scale * mu, cinv / scale, log_norm)
        self._stack, self._stack_const = stack, const
        self._big = torch.finfo(dtype).max / 4  # an overflowing distance stops here: results stay finite
        # a frame is within max_standardised of loc when ‖z − c_0‖∞ is this far at most (c_0 the first reference;
        # the margin keeps the bound on the safe side of the rounding of z − c_0)
        c0 = float(((self.parts[0][0] - loc) / scale).abs().max()) if D else 0.0
        self._frame_reach = max_standardised(dtype) * (1 - 1e-9) - c0

    def compiled_tables(self) -> tuple:
        """The whitened Gaussians for the compiled loops (:func:`._scan_math.densities`; CPU only), built once, float64:
        the means in the user's units, (D, L); W_l = C_l⁻¹ S⁻¹ (lower triangular) row by row, (D(D+1)/2, L), entry
        W[a, j] at row a(a+1)/2 + j; log_norm (L,); the clamp of a distance; for the live step's range test, the
        first reference c_0 (D,), 1/scale (D,) and the largest ‖(y − c_0) / scale‖∞ of a frame."""
        if getattr(self, "_compiled", None) is None:
            means, whiten, log_norm = self._node_tables
            D = means.shape[1]
            rows, cols = torch.tril_indices(D, D)  # row by row: (0, 0), (1, 0), (1, 1), ...
            arrays = [means.T, whiten[:, rows, cols].T, log_norm, self._refs[0], self._inv_scale]
            arrays = [a.detach().to(torch.float64).contiguous().numpy() for a in arrays]
            self._compiled = (*arrays[:3], float(self._big), *arrays[3:], float(self._frame_reach))
        return self._compiled

    @property
    def precision(self) -> Tensor:
        """(L, D, D) Σ_l⁻¹ in the user's units."""
        inv = self._inv_scale
        return (inv[:, None] * self._prec * inv[None, :]).to(self.means.dtype)

    def _mahalanobis(self, y: Tensor) -> Tensor:
        """(N, D) float64, user units -> (N, L): (z − μ_l)ᵀ P_l (z − μ_l), expanded about each group's reference."""
        N, D = y.shape
        cols = []
        for ref, quad, lin, const in self.parts:
            d = ((y - ref) * self._inv_scale).to(quad.dtype)  # z − c_g
            dd = (d[:, :, None] * d[:, None, :]).reshape(N, D * D)
            cols.append(torch.addmm(const, dd, quad).addmm_(d, lin))
        if self.order is None:
            return cols[0]
        return torch.index_select(torch.cat(cols, 1), 1, self.order)

    def frame_log_prob(self, y: Tensor, shape: tuple[int, ...]) -> Tensor | None:
        """A live frame's :meth:`log_prob` in as few kernel launches as possible, or None to say "check it first".

        ``y`` of ``shape``, (D,) or (B, D), in the model's dtype and device -> (B, L). None where ``y`` is of
        another shape, dtype or device, or holds a value that is not finite or may lie farther than
        :func:`max_standardised` from the features' mean: the caller validates it
        (:func:`ghdbn_torch.inference.checks.check_frame`, which refuses it or passes it) and calls
        :meth:`log_prob`. The range test is one bound, ‖z − c_0‖∞ + ‖c_0‖∞, on the difference the expansion
        forms anyway, so a frame that passes it is one the full check accepts.
        """
        if y.dtype != self.means.dtype or y.device != self.means.device or tuple(y.shape) != shape:
            return None
        D = self.means.shape[1]
        y = y.reshape(-1, D).to(torch.float64)
        if self.order is None:  # one group
            d = (y - self._refs) * self._inv_scale  # z − c_0
            if not float(d.abs().amax()) <= self._frame_reach:  # also NaN and infinities
                return None
            d = d.to(self._stack.dtype)
            dd = d.T * d if d.shape[0] == 1 else d[:, :, None] * d[:, None, :]  # the outer product
            feats = torch.cat([dd.reshape(-1, D * D), d], 1)
        else:
            d = (y[:, None, :] - self._refs) * self._inv_scale  # (N, G, D): z − c_g
            if not float(d[:, 0].abs().amax()) <= self._frame_reach:
                return None
            d = d.to(self._stack.dtype)
            feats = torch.cat([(d[..., :, None] * d[..., None, :]).flatten(1), d.flatten(1)], 1)
        maha = torch.addmm(self._stack_const, feats, self._stack)
        return torch.sub(self.log_norm, maha.clamp_(0.0, self._big), alpha=0.5)

    def log_prob(self, y: Tensor, chunk: int = 1 << 16) -> Tensor:
        """(..., D) observations in the user's units -> (..., L): log-density under each node's Gaussian."""
        shape, D = y.shape[:-1], y.shape[-1]
        flat = y.reshape(-1, D)
        out = []
        for start in range(0, max(flat.shape[0], 1), chunk):
            maha = self._mahalanobis(flat[start:start + chunk].to(torch.float64))
            maha = torch.nan_to_num_(maha.clamp_(0.0, self._big), nan=self._big)
            out.append(self.log_norm - 0.5 * maha)
        return (out[0] if len(out) == 1 else torch.cat(out, 0)).reshape(*shape, self.means.shape[0])
