"""Recognise a corpus of recordings on Ray: each read (tracked and featurised) as a Ray task, filtered in
batches by Ray actors, written per recording, resumable.

The pipeline (:func:`recognise`):

1. every recording (:mod:`.inputs`) is read by a task (``num_cpus=1``): a video is tracked and
   featurised as ``ghdbn features`` does, a features file is loaded; a bounded number are in flight;
2. the features of ``batch_size`` recordings at a time go to one of ``actors`` Ray actors
   (:class:`Recogniser`), which hold the model, loaded from the bytes of its safetensors file put once
   in Ray's object store, on the CPU or, with ``gpus``, on a GPU each; a batch is filtered at once,
   padded, with its lengths (:meth:`ghdbn_torch.GHDBN.filter` and :meth:`~ghdbn_torch.GHDBN.log_likelihood`);
3. the driver writes, per recording, ``NAME.npz`` (``posterior`` (T, H) = P(XH_t | y_1:t),
   ``log_likelihood``, ``actions``, the XH names) and then ``NAME.json`` (the summary: the most probable action of
   each segment, timings), and at the end ``summary.json`` over the corpus, with a progress bar over
   recordings.

**The same numbers as one process.** A recording's posterior is ``model.filter`` of its features;
filtered in a padded batch, it equals the recording filtered alone to float rounding (a column of a
batched product is not bitwise a batch of one): ``tests/test_scale.py`` checks 1e-10 in float64.

**Failures and resume.** A recording that cannot be read, or whose frames the model refuses, is
reported in ``summary.json`` with its error (``status: "failed"``) and the others complete; its
``NAME.json`` is not written. A recording is done when its ``NAME.json`` says ``"ok"`` for the same
input path and the same model file (its SHA-256): a rerun skips it (``status: "skipped"`` in that
run's summary) and does only the rest (the failed ones again). Each file is written to a temporary
name and renamed, and ``NAME.json`` last, so a run killed midway never leaves a recording half done.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from .._files import atomic_write
from . import require_ray
from .inputs import KINDS, find_recordings, read_features

__all__ = ["Recogniser", "recognise", "segments"]

SUMMARY = "summary.json"


def segments(posterior: np.ndarray, names: list[str]) -> list[dict]:
    """The runs of the most probable XH of a posterior (T, H): ``[{start, stop, high_state, action,
    mean_probability}]``, ``stop`` exclusive, ``mean_probability`` the run's mean P(XH = its state)."""
    best = posterior.argmax(1)
    cuts = np.flatnonzero(np.diff(best)) + 1
    out = []
    for s, e in zip(np.r_[0, cuts], np.r_[cuts, len(best)]):
        h = int(best[s])
        out.append({"start": int(s), "stop": int(e), "high_state": h, "action": names[h],
                    "mean_probability": float(posterior[s:e, h].mean())})
    return out


def _action_names(model) -> list[str]:
    """The model's XH names where it has them (``model.name_high_state``), else ``XH<h>``."""
    return [n if n else f"XH{h}" for h, n in enumerate(model.high_state_names)]


class Recogniser:
    """A Ray actor's state: the model, loaded from its file's bytes, filtering batches of recordings.

    Args:
        model_bytes: the safetensors file of a :class:`~ghdbn_torch.GHDBN`.
        device: ``"cpu"`` or ``"cuda"``.
        threads: torch intra-op threads of this actor.
    """

    def __init__(self, model_bytes: bytes, device: str = "cpu", threads: int = 1):
        import torch

        from ..models.ghdbn import GHDBN

        torch.set_num_threads(threads)
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "model.safetensors"
            path.write_bytes(model_bytes)
            self.model = GHDBN.load(path, device=device)
        self.device = device

    def filter_batch(self, items: list) -> list[dict]:
        """``[(name, features (T, D) or an object ref to them)]`` -> per recording ``{name, posterior,
        log_likelihood, filter_seconds}`` or ``{name, error}``. Filtered as one padded batch; if the model
        refuses the batch, each recording alone, so that one bad recording fails alone."""
        ray = require_ray()
        names = [n for n, _ in items]
        feats = [f if isinstance(f, np.ndarray) else ray.get(f) for _, f in items]
        start = time.perf_counter()
        try:
            posts, lls = self._filter(feats)
        except (ValueError, TypeError):
            out = []
            for n, f in zip(names, feats):
                one = time.perf_counter()
                try:
                    (p,), (ll,) = self._filter([f])
                except (ValueError, TypeError) as e:
                    out.append({"name": n, "error": f"{type(e).__name__}: {e}"})
                    continue
                out.append({"name": n, "posterior": p, "log_likelihood": ll, "filter_seconds":
                            time.perf_counter() - one})
            return out
        per_frame = (time.perf_counter() - start) / max(sum(len(f) for f in feats), 1)
        return [{"name": n, "posterior": p, "log_likelihood": ll, "filter_seconds": per_frame * len(p)}
                for n, p, ll in zip(names, posts, lls)]

    def _filter(self, feats: list[np.ndarray]) -> tuple[list[np.ndarray], list[float]]:
        import torch

        lengths = torch.tensor([len(f) for f in feats])
        x = torch.zeros(len(feats), int(lengths.max()), feats[0].shape[1], dtype=torch.float64)
        for b, f in enumerate(feats):
            x[b, :len(f)] = torch.from_numpy(f)
        x = x.to(self.device)
        lengths = lengths.to(self.device)
        res = self.model.filter(x, lengths, full=True)  # the posterior and log p(y_1:T) from one pass
        post, ll = res.high.cpu().numpy(), res.log_likelihood.cpu().numpy()
        return [post[b, :len(f)] for b, f in enumerate(feats)], [float(v) for v in ll]


def _read_task(path: str, kind: str, dim: int, num_objects: int):
    """The Ray task of one recording: (info, features)."""
    feats, info = read_features(path, kind, dim, num_objects)
    return info, feats


def _write_json(path: Path, obj) -> None:
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1)
    atomic_write(path, write)


def _done(out: Path, rec, digest: str) -> dict | None:
    """The summary of a recording already done for this input and model, else None."""
    path = out / f"{rec.name}.json"
    if not (path.is_file() and (out / f"{rec.name}.npz").is_file()):
        return None
    try:
        s = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    ok = isinstance(s, dict) and s.get("status") == "ok" and s.get("input") == rec.path and s.get(
        "model_sha256") == digest
    return s if ok else None


def recognise(model_path, inputs, out, *, address: str | None = None, gpus: int = 0, batch_size: int = 16,
              actors: int | None = None, kind: str = "recognition", num_objects: int = 1, progress: bool = True,
              max_in_flight: int | None = None) -> dict:
    """Recognise every recording of ``inputs`` with the model file ``model_path``; write into ``out``.

    Args:
        model_path: a model file written by :meth:`ghdbn_torch.GHDBN.save`.
        inputs: videos, features files, or folders of them (:func:`.inputs.find_recordings`).
        out: the output folder (created).
        address: a Ray cluster to join (``ray.init(address=...)``); None: the Ray already initialised in
            this process, or a local one on this machine's CPUs.
        gpus: GPUs to use: that many actors, one GPU each (0: CPU actors).
        batch_size: recordings filtered at once by an actor.
        actors: CPU actors (default 1; with ``gpus``, ``gpus``).
        kind: which features of a video (or named columns): ``"recognition"``, ``"imitation"`` or ``"all"``.
        num_objects: objects tracked in a video.
        progress: a progress bar over recordings.
        max_in_flight: reads in flight at once (default four per CPU of the Ray cluster).

    Returns:
        The summary written to ``out/summary.json``.
    """
    for name, value, low in (("gpus", gpus, 0), ("batch_size", batch_size, 1), ("num_objects", num_objects, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    if actors is not None and (isinstance(actors, bool) or not isinstance(actors, int) or actors < 1):
        raise ValueError(f"actors must be None or an int >= 1, got {actors!r}")
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    ray = require_ray()  # before any work: a missing extra says so first
    from ..models.ghdbn import GHDBN

    model_path = Path(model_path)
    model_bytes = model_path.read_bytes() if model_path.is_file() else None
    if model_bytes is None:
        raise FileNotFoundError(f"model file not found: {str(model_path)!r}")
    model = GHDBN.load(model_path)  # refuses a damaged or foreign file here, before any work
    model._require_trained()
    digest = hashlib.sha256(model_bytes).hexdigest()
    names = _action_names(model)
    recs = find_recordings(inputs)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started_here = not ray.is_initialized()
    if started_here:
        if address is not None:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
    t0 = time.perf_counter()
    try:
        results = _run(ray, recs, out, model, model_bytes, digest, names, gpus, batch_size,
                       actors if actors is not None else max(gpus, 1), kind, num_objects, progress, max_in_flight)
    finally:
        if started_here:
            ray.shutdown()
    wall = time.perf_counter() - t0
    ok = [r for r in results if r["status"] == "ok"]
    summary = {
        "model": str(model_path.resolve()), "model_sha256": digest, "actions": names,
        "recordings": len(results), "ok": len(ok), "skipped": sum(r["status"] == "skipped" for r in results),
        "failed": sum(r["status"] == "failed" for r in results),
        "frames": sum(r["frames"] for r in ok), "wall_seconds": wall,
        "frames_per_second": sum(r["frames"] for r in ok) / wall if wall > 0 and ok else None,
        "settings": {"address": address, "gpus": gpus, "batch_size": batch_size, "kind": kind,
                     "num_objects": num_objects},
        "results": results,
    }
    _write_json(out / SUMMARY, summary)
    return summary


def _run(ray, recs, out, model, model_bytes, digest, names, gpus, batch_size, actors, kind, num_objects, progress,
         max_in_flight) -> list[dict]:
    """The driver loop: reads in flight, batches to idle actors, outputs written as they come back."""
    from tqdm import tqdm

    order = {r.name: k for k, r in enumerate(recs)}
    results: dict[str, dict] = {}
    todo = []
    for r in recs:
        s = _done(out, r, digest)
        if s is None:
            todo.append(r)
        else:
            results[r.name] = {"name": r.name, "input": r.path, "status": "skipped", "frames": s.get("frames", 0)}
    bar = tqdm(total=len(recs), unit="recording", desc="recognise", disable=not progress, initial=len(results))
    if max_in_flight is None:
        max_in_flight = 4 * max(int(ray.cluster_resources().get("CPU", 1)), 1)
    read = ray.remote(num_cpus=1, max_retries=0)(_read_task).options(num_returns=2)
    device = "cuda" if gpus else "cpu"
    cls = ray.remote(num_cpus=0 if gpus else 1, num_gpus=1 if gpus else 0)(Recogniser)
    model_ref = ray.put(model_bytes)
    pool = [cls.remote(model_ref, device) for _ in range(actors)]
    idle = list(pool)
    reading: dict = {}  # info ref -> (recording, features ref)
    filtering: dict = {}  # result ref -> (actor, [(recording, info)])
    batch: list = []  # [(recording, info, features ref)] read, waiting for an actor
    queue = list(reversed(todo))

    def fail(rec, err, info=None):
        results[rec.name] = {"name": rec.name, "input": rec.path, "status": "failed", "error": err,
                             "frames": 0 if info is None else info["frames"]}
        bar.update(1)

    try:
        while queue or reading or filtering or batch:
            while queue and len(reading) < max_in_flight:
                rec = queue.pop()
                info_ref, feats_ref = read.remote(rec.path, kind, model.obs_dim, num_objects)
                reading[info_ref] = (rec, feats_ref)
            while idle and batch and (len(batch) >= batch_size or not (queue or reading)):
                take, batch = batch[:batch_size], batch[batch_size:]
                actor = idle.pop()
                ref = actor.filter_batch.remote([(rec.name, f) for rec, _, f in take])
                filtering[ref] = (actor, [(rec, info) for rec, info, _ in take])
            waiting = list(reading) + list(filtering)
            if not waiting:
                continue
            done, _ = ray.wait(waiting, num_returns=1, timeout=1.0)
            for ref in done:
                if ref in reading:
                    rec, feats_ref = reading.pop(ref)
                    try:
                        info = ray.get(ref)
                    except Exception as e:  # the task's error, as the recording's
                        fail(rec, _task_error(e))
                        continue
                    batch.append((rec, info, feats_ref))
                else:
                    actor, items = filtering.pop(ref)
                    try:
                        got = ray.get(ref)
                    except Exception as e:  # the actor failed (or died) on this batch: its recordings fail
                        err = _task_error(e)
                        for rec, info in items:
                            fail(rec, err, info)
                        if isinstance(e, ray.exceptions.RayActorError):
                            pool.remove(actor)
                            actor = cls.remote(model_ref, device)
                            pool.append(actor)
                        idle.append(actor)
                        continue
                    idle.append(actor)
                    for (rec, info), res in zip(items, got):
                        if "error" in res:
                            fail(rec, res["error"], info)
                            continue
                        results[rec.name] = _write_recording(out, rec, info, res, digest, names)
                        bar.update(1)
    finally:
        bar.close()
        for a in pool:
            ray.kill(a)
    return sorted(results.values(), key=lambda r: order[r["name"]])


def _task_error(e: Exception) -> str:
    """The recording's own error out of Ray's wrapper: ``Type: message``."""
    cause = getattr(e, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}"
    return f"{type(e).__name__}: {str(e).strip().splitlines()[-1] if str(e).strip() else ''}"


def _write_recording(out: Path, rec, info: dict, res: dict, digest: str, names: list[str]) -> dict:
    """Write NAME.npz then NAME.json; return the recording's line of the corpus summary."""
    post = res["posterior"]

    def write_npz(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, posterior=post, log_likelihood=np.float64(res["log_likelihood"]),
                     actions=np.asarray(names))
    atomic_write(out / f"{rec.name}.npz", write_npz)
    segs = segments(post, names)
    line = {"name": rec.name, "input": rec.path, "status": "ok", "frames": info["frames"], "fps": info["fps"],
            "log_likelihood": res["log_likelihood"], "segments": segs,
            "timings": {"read_seconds": info["read_seconds"], "filter_seconds": res["filter_seconds"]},
            "model_sha256": digest, "posterior": f"{rec.name}.npz"}
    _write_json(out / f"{rec.name}.json", line)
    return {k: line[k] for k in ("name", "input", "status", "frames", "log_likelihood", "timings")} | {
        "actions": [s["action"] for s in segs]}
