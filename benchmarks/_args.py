"""Command-line options the protocol benchmarks share (``recognition.py``, ``robustness.py``,
``structure_ceiling.py``), and the worker pool the per-source ones run their runs in."""
from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context

__all__ = ["add_model_arguments", "add_source_arguments", "model_settings", "run_pool", "seed_list"]


def add_model_arguments(ap: argparse.ArgumentParser) -> None:
    """``--model`` (JSON GHDBN settings over the defaults) and ``--scaling`` (the protocol's)."""
    ap.add_argument("--model", default="{}", help="JSON GHDBN settings over the defaults (default: none)")
    ap.add_argument("--scaling", default="train", choices=("train", "model", "standardise"),
                    help="the model's feature scaling (default train: the training frames' statistics, fixed; "
                         "model: its own online scaling; see ghdbn_torch.experiments.protocol.run_protocol)")


def model_settings(ap: argparse.ArgumentParser, args: argparse.Namespace) -> dict:
    """The ``--model`` settings as a dict, or an argparse error (exit 2) saying what came."""
    try:
        model = json.loads(args.model)
    except json.JSONDecodeError as e:
        ap.error(f"--model must be a JSON object of GHDBN settings, got {args.model!r}: {e}")
    if not isinstance(model, dict):
        ap.error(f"--model must be a JSON object, got {args.model!r}")
    return model


def seed_list(text: list[str]) -> list[int]:
    """``--seeds`` as ints: each item a seed (``100``) or an inclusive range (``100-119``)."""
    out = []
    for t in text:
        a, _, b = t.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def add_source_arguments(ap: argparse.ArgumentParser, sources: dict) -> None:
    """``--sources`` (names of ``sources``, default all) and ``--seeds`` (default: each source's own ``"seeds"``)."""
    ap.add_argument("--sources", nargs="+", default=list(sources), choices=list(sources), metavar="SOURCE",
                    help=f"which sources (default all: {', '.join(sources)})")
    ap.add_argument("--seeds", nargs="+", metavar="SEED",
                    help="seeds for every chosen source, e.g. 100-119 or 100 101 (default: each source's own)")


def run_pool(tasks, run, jobs: int, desc: str, show) -> list:
    """``run(*task)`` for every task in ``jobs`` spawned worker processes, the costliest first as given; each
    result, as it comes, passed to ``show`` (which prints it) and returned in that order, under a tqdm bar."""
    from tqdm import tqdm

    out = []
    with ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(run, *t) for t in tasks]
        for f in tqdm(as_completed(futures), total=len(futures), desc=desc, unit="run"):
            out.append(f.result())
            show(out[-1])
    return out
