"""Gaussian observation model of Y given XL: one full-covariance Gaussian per ITM node.

Notation: L = XL states, D = features, N = any number of observations (batch and time folded).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["GaussianEmission"]


class GaussianEmission:
    """log N(y | μ_l, Σ_l) for every node l, compiled once from (L, D) means and (L, D, D) covariances.

    The Cholesky factors and the quadratic forms are computed here, once, not per frame. With
    P_l = Σ_l⁻¹, (y − μ_l)ᵀ P_l (y − μ_l) = vec(y yᵀ)·vec(P_l) − 2 yᵀ P_l μ_l + μ_lᵀ P_l μ_l, so a
    batch of N observations costs two matrix products, (N, D²)(D², L) and (N, D)(D, L), and no
    (N, L, D) intermediate.
    """

    def __init__(self, means: Tensor, covariances: Tensor):
        chol = torch.linalg.cholesky(covariances)
        L, D = means.shape
        eye = torch.eye(D, dtype=means.dtype, device=means.device).expand_as(chol)
        cinv = torch.linalg.solve_triangular(chol, eye, upper=False)  # C⁻¹, (L, D, D)
        prec = cinv.transpose(-1, -2) @ cinv  # Σ⁻¹ = C⁻ᵀ C⁻¹
        self.means = means
        self.precision = prec  # (L, D, D)
        self.quad = prec.reshape(L, D * D).T.contiguous()  # (D², L)
        pm = (prec @ means[:, :, None])[:, :, 0]  # (L, D): P_l μ_l
        self.lin = (2.0 * pm).T.contiguous()  # (D, L)
        self.const = (means * pm).sum(-1)  # (L,): μ_lᵀ P_l μ_l
        self.log_norm = -torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1) - 0.5 * D * math.log(2 * math.pi)

    def log_prob(self, y: Tensor, chunk: int = 1 << 16) -> Tensor:
        """(..., D) -> (..., L): log-density of each observation under each node's Gaussian."""
        shape, D = y.shape[:-1], y.shape[-1]
        flat = y.reshape(-1, D)
        out = []
        for start in range(0, max(flat.shape[0], 1), chunk):
            part = flat[start:start + chunk]
            yy = (part[:, :, None] * part[:, None, :]).reshape(-1, D * D)
            maha = yy @ self.quad - part @ self.lin + self.const
            out.append(self.log_norm - 0.5 * maha.clamp_min(0))
        return torch.cat(out, 0).reshape(*shape, self.means.shape[0])
