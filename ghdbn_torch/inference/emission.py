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

    The Cholesky factors are computed here, once, not per frame.
    """

    def __init__(self, means: Tensor, covariances: Tensor):
        chol = torch.linalg.cholesky(covariances)
        eye = torch.eye(means.shape[-1], dtype=means.dtype, device=means.device).expand_as(chol)
        self.means = means
        # Σ^{-1} = C^{-T} C^{-1}; rows of ``prec_chol`` map a difference to whitened coordinates.
        self.prec_chol = torch.linalg.solve_triangular(chol, eye, upper=False)  # C^{-1}, (L, D, D)
        D = means.shape[-1]
        self.log_norm = -torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1) - 0.5 * D * math.log(2 * math.pi)

    def log_prob(self, y: Tensor, chunk: int = 65536) -> Tensor:
        """(..., D) -> (..., L): log-density of each observation under each node's Gaussian."""
        shape = y.shape[:-1]
        flat = y.reshape(-1, y.shape[-1])
        out = []
        for start in range(0, max(flat.shape[0], 1), chunk):
            part = flat[start:start + chunk]
            diff = part[:, None, :] - self.means[None]  # (n, L, D)
            z = torch.einsum("nld,led->nle", diff, self.prec_chol)
            out.append(self.log_norm - 0.5 * (z * z).sum(-1))
        return torch.cat(out, 0).reshape(*shape, self.means.shape[0])
