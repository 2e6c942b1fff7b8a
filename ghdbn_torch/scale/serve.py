"""Live streams at scale: one batched :class:`~ghdbn_torch.inference.streams.KeyedStream` inside a Ray actor
that many clients push frames to, and get P(XH_t | y_1:t) back.

:class:`StreamServer` is an async Ray actor (:func:`stream_server` starts one): its methods run on one
event loop, so the stream set is never touched by two calls at once. A :meth:`~StreamServer.push` does not
step by itself: it queues its frames and awaits them; the frames queued while the loop was busy are
stepped together, in one masked step of the stream set (micro-batching). A push of ids that an earlier
queued push also steps waits for the next step; but Ray does not promise that an async actor starts calls
in the order they were sent, so a client waits for a push's reply before pushing the same streams again
(as a live feed does: one frame, one posterior). A push the stream set refuses (an unknown id, a wrong
shape) gets its own error; the others in its step are not affected.

Clients call it like any Ray actor::

    server = stream_server(model_path)                     # a Ray actor; ray.init() first
    ray.get(server.open.remote(["cam0", "cam1"]))
    post = ray.get(server.push.remote(["cam0", "cam1"], frames))   # (2, D) -> (2, H) numpy

``benchmarks/serve_load.py`` drives one with many simulated streams over loopback.
"""
from __future__ import annotations

import asyncio
import tempfile
import time
from pathlib import Path

import numpy as np

from . import require_ray

__all__ = ["StreamServer", "stream_server"]


class StreamServer:
    """A Ray actor's state: the model's :class:`~ghdbn_torch.inference.streams.KeyedStream`, stepped in
    micro-batches of the frames pushed meanwhile.

    Args:
        model_bytes: the safetensors file of a trained :class:`~ghdbn_torch.GHDBN`.
        device: ``"cpu"`` or ``"cuda"``.
        threads: torch intra-op threads.
        capacity: stream slots allocated at the start.
    """

    def __init__(self, model_bytes: bytes, device: str = "cpu", threads: int = 1, capacity: int = 1024):
        import torch

        from ..models.ghdbn import GHDBN

        torch.set_num_threads(threads)
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "model.safetensors"
            path.write_bytes(model_bytes)
            self.model = GHDBN.load(path, device=device)
        self.streams = self.model.streams(capacity=capacity)
        self._queue: list = []  # [(ids, frames, future)] waiting for the next step
        self._scheduled = False
        self._steps, self._frames, self._step_seconds, self._largest = 0, 0, 0.0, 0

    async def open(self, ids) -> None:
        """Open streams ``ids`` (their next frame is their first)."""
        self.streams.add(*ids)

    async def close(self, ids) -> None:
        """Close streams ``ids``."""
        self.streams.drop(*ids)

    async def reset(self, ids) -> None:
        """Restart streams ``ids`` from their next frame."""
        self.streams.reset(*ids)

    async def push(self, ids, frames) -> np.ndarray:
        """One frame for each of ``ids``: ``frames`` (K, D) in the user's units -> (K, H) P(XH_t | y_1:t)."""
        fut = asyncio.get_running_loop().create_future()
        self._queue.append((list(ids), frames, fut))
        if not self._scheduled:
            self._scheduled = True
            asyncio.get_running_loop().call_soon(self._drain)
        return await fut

    async def stats(self) -> dict:
        """Steps taken, frames stepped, seconds spent stepping, the largest step (frames), open streams."""
        return {"steps": self._steps, "frames": self._frames, "step_seconds": self._step_seconds,
                "largest_step": self._largest, "open_streams": len(self.streams)}

    def _drain(self) -> None:
        """Step everything queued: in rounds, each round a run of pushes with no id twice."""
        self._scheduled = False
        queue, self._queue = self._queue, []
        while queue:
            seen, take = set(), []
            while queue and not seen.intersection(queue[0][0]):
                item = queue.pop(0)
                seen.update(item[0])
                take.append(item)
            self._step(take)

    def _step(self, items: list) -> None:
        import torch

        start = time.perf_counter()
        try:
            ids = [i for it in items for i in it[0]]
            frames = np.concatenate([np.asarray(it[1], dtype=np.float64).reshape(len(it[0]), -1) for it in items])
            post = self.streams.step(ids, torch.from_numpy(frames)).cpu().numpy()
        except (ValueError, TypeError) as e:
            if len(items) > 1:  # one push is bad: step each alone, so that it alone fails
                for it in items:
                    self._step([it])
                return
            items[0][2].set_exception(e)
            return
        self._steps += 1
        self._frames += len(ids)
        self._largest = max(self._largest, len(ids))
        self._step_seconds += time.perf_counter() - start
        k = 0
        for it_ids, _, fut in items:
            if not fut.done():
                fut.set_result(post[k:k + len(it_ids)])
            k += len(it_ids)


def stream_server(model_path, *, device: str = "cpu", threads: int = 1, capacity: int = 1024, num_cpus: float = 1,
                  num_gpus: float = 0, max_concurrency: int = 10000):
    """Start a :class:`StreamServer` actor holding the model file ``model_path`` (Ray must be initialised)."""
    ray = require_ray()
    data = Path(model_path).read_bytes()
    cls = ray.remote(num_cpus=num_cpus, num_gpus=num_gpus, max_concurrency=max_concurrency)(StreamServer)
    return cls.remote(data, device, threads, capacity)
