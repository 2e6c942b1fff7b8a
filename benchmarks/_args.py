"""Command-line options the protocol benchmarks share (``recognition.py``, ``robustness.py``)."""
from __future__ import annotations

import argparse
import json

__all__ = ["add_model_arguments", "model_settings"]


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
