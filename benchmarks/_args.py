"""Command-line options the protocol benchmarks share (``recognition.py``, ``robustness.py``,
``structure_ceiling.py``), and the worker pool the per-source ones run their runs in."""
from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context

__all__ = ["REFERENCE_STRUCTURES", "add_model_arguments", "add_reference_arguments", "add_source_arguments",
           "check_reference", "model_settings", "reference_assignment", "reference_texts", "run_pool", "seed_list"]

#: the structures a protocol benchmark can impose instead of learning one, references and never results:
#: name -> (its flag, the settings' ``"structure"`` in the results file, the results' ``"structure"`` description)
REFERENCE_STRUCTURES = {
    "labels": ("--oracle-structure", "training labels", "training labels (oracle)"),
    "singletons": ("--singleton-structure", "each demonstration its own XH",
                   "each demonstration its own XH (no structure learned)"),
}


def add_model_arguments(ap: argparse.ArgumentParser) -> None:
    """``--model`` (JSON GHDBN settings over the defaults) and ``--scaling`` (the protocol's)."""
    ap.add_argument("--model", default="{}", help="JSON GHDBN settings over the defaults (default: none)")
    ap.add_argument("--scaling", default="train", choices=("train", "model", "standardise"),
                    help="the model's feature scaling (default train: the training frames' statistics, fixed; "
                         "model: its own online scaling; see ghdbn_torch.experiments.protocol.run_protocol)")


def add_reference_arguments(ap: argparse.ArgumentParser) -> None:
    """``--oracle-structure`` and ``--singleton-structure`` (one at most; ``args.reference``: ``"labels"``,
    ``"singletons"`` or None): a structure given instead of learned, everything after it the protocol's."""
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--oracle-structure", dest="reference", action="store_const", const="labels",
                       help="the training labels decide each demonstration's XH (the structure ceiling; labels reach "
                            "the structure only, naming stays training-only); --out is then required")
    group.add_argument("--singleton-structure", dest="reference", action="store_const", const="singletons",
                       help="every demonstration its own XH, named from its own training label (no structure "
                            "learned: what the learned structure adds is measured against it); --out is then required")


def check_reference(ap: argparse.ArgumentParser, args: argparse.Namespace, model: dict) -> None:
    """An argparse error (exit 2) where a reference structure is asked for without ``--out`` (it would overwrite
    the headline) or with a ``"structure"`` in ``--model`` (two structures)."""
    if args.reference is not None and (args.out is None or "structure" in model):
        flag = REFERENCE_STRUCTURES[args.reference][0]
        ap.error(f"{flag} needs --out (it is not the headline) and no 'structure' in --model")


def reference_assignment(reference: str, train_labels) -> list[int]:
    """The XH of each training demonstration under a reference structure: ``"labels"``, its action's
    (:func:`ghdbn_torch.experiments.studies.oracle_assignment`); ``"singletons"``, its own."""
    from ghdbn_torch.experiments.studies import oracle_assignment

    labels = [int(c) for c in train_labels]
    if reference == "labels":
        return oracle_assignment(labels)
    if reference == "singletons":
        return list(range(len(labels)))
    raise ValueError(f"reference must be one of {tuple(REFERENCE_STRUCTURES)}, got {reference!r}")


def reference_texts(reference: str | None, model: dict, settings: dict) -> tuple[dict, str]:
    """The results file's ``"settings"`` and ``"structure"``: under a reference, ``model`` with the reference's name
    as its structure; otherwise ``settings`` (what the protocol used) and ``"learned"``."""
    if reference is None:
        return settings, "learned"
    _, name, description = REFERENCE_STRUCTURES[reference]
    return {**model, "structure": name}, description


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
