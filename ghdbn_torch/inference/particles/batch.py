"""The particle filters over a whole batch of sequences: :func:`particle_filter`."""
from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import NamedTuple

import torch
from torch import Tensor

from .estimates import estimate_block
from .stream import ParticleFilterStream

__all__ = ["ParticleFilterResult", "particle_filter"]


class ParticleFilterResult(NamedTuple):
    """Output of :func:`particle_filter`.

    Attributes:
        filtered_high_probs: (B, T, H) estimates of P(XH_t | y_1:t); zero past a stream's length.
        log_likelihood: (B,) estimates of log p(y_1:T) (their exponentials are unbiased).
    """

    filtered_high_probs: Tensor
    log_likelihood: Tensor


@contextmanager
def _intra_op_threads(threads: int | None) -> Iterator[None]:
    """torch's intra-op threads set to ``threads`` inside the block (None: left alone)."""
    if threads is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@torch.no_grad()
def particle_filter(model, obs: Tensor, lengths: Tensor | None = None, *, rao_blackwellised: bool = False,
                    num_particles: int = 1000, generator: torch.Generator | None = None,
                    resampling: str = "systematic", ess_threshold: float = 0.5, on_degenerate: str = "recover",
                    proposal: str = "optimal", time_chunk: int = 256, threads: int | None = None
                    ) -> ParticleFilterResult:
    """Filter a batch with SMC or the RBPF: obs (B, T, D), lengths (B,) or None.

    Args:
        model: a trained GHDBN (or :class:`.tables.ParticleTables`).
        obs: (B, T, D) observations, on the model's device and dtype.
        lengths: (B,) long valid lengths of a padded batch, or None.
        rao_blackwellised, num_particles, generator, resampling, ess_threshold, on_degenerate, proposal: as in
            :class:`.stream.ParticleFilterStream`, whose step this runs once per frame (the same draws: a
            stream fed the same frames gives the same result). ``generator=None`` draws from a fresh,
            OS-seeded generator: pass a seeded one for a reproducible result.
        time_chunk: frames whose emission log-probs (and frame tables) are computed at once.
        threads: None (default) leaves torch's intra-op threads as they are. An int runs the filter on
            that many, restoring the setting after (``torch.set_num_threads`` is process-wide: other
            threads of the caller's program see it meanwhile). A stream of a few particles is a chain of
            small sequential operations, which one thread can run faster than several; the result is
            the same. The caller's choice: see ``benchmarks/particles.py --threads``.

    Returns:
        :class:`ParticleFilterResult` (P(XH_t | y_1:t) estimates (B, T, H), log p(y) estimates (B,)).
    """
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads must be None or a positive int, got {threads!r}")
    B, T, _ = obs.shape
    f = ParticleFilterStream(model, B, num_particles, generator, rao_blackwellised, resampling, ess_threshold,
                             on_degenerate, proposal)
    H = f.tables.H
    post, pending = [], []
    step = max(1, min(time_chunk, f._prepare_frames))
    # every stream is live before the shortest length: one read of it here, not a check of the live
    # mask on the host at every frame
    all_live = T if lengths is None else int(lengths.min()) if B else 0
    with _intra_op_threads(threads):
        for t0 in range(0, T, step):
            frames = f._prepare(f.tables.emission.log_prob(obs[:, t0:t0 + step]))  # (B, t, L) -> t frames
            for k, frame in enumerate(frames):
                t = t0 + k  # from all_live on, some stream has ended: the mask is known not to be all True
                f._advance(frame, None if t < all_live else t < lengths, T - t, pending, partial=True)
                if len(pending) >= f._flush_frames:
                    post.append(_flush(f, pending))
        if pending:
            post.append(_flush(f, pending))
    post = torch.cat(post).transpose(0, 1) if post else obs.new_zeros(B, 0, H)
    return ParticleFilterResult(post, f._loglik)


def _flush(f: ParticleFilterStream, pending: list) -> Tensor:
    """The estimates (F, B, H) of the frames in ``pending`` (emptied), their increments added to f's log p̂."""
    post, inc = estimate_block(pending, f.B, f.num_particles, f.tables.H)
    f._loglik = f._loglik + inc
    pending.clear()
    return post
