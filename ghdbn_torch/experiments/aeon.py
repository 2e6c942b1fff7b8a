"""Real recordings shipped inside aeon's wheel (``aeon/datasets/data``), as protocol splits.

:func:`read_ts` reads the sktime/aeon ``.ts`` format from the installed files (nothing is
downloaded); :func:`aeon_split` makes a seeded choice of ``k`` single-class TRAIN recordings per
class the demonstrations and seeded chains of held-out TEST recordings (each chaining at least two
classes) the test activities (:func:`chain_split`). Every function is deterministic given its seed.
"""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .protocol import Split

__all__ = ["AEON_SETS", "SourceUnavailable", "TSData", "aeon_data_dir", "aeon_split", "chain_split", "load_aeon",
           "read_ts"]

_AEON_TAG = 0xAE0  # seed-sequence tag of the aeon sources


class SourceUnavailable(RuntimeError):
    """A source cannot run here (e.g. aeon is not installed); the message says why."""


# ---------------------------------------------------------------------------------------------- aeon's files
@dataclass
class TSData:
    """One ``.ts`` file (the sktime/aeon time-series format).

    Attributes:
        problem: ``@problemName``.
        classes: the class names of ``@classLabel``, in the header's order.
        series: per case, a float64 ``(T, D)`` array (trailing missing values dropped).
        labels: per case, its class name.
        header: every ``@key value`` of the header, keys lower-cased.
    """

    problem: str
    classes: tuple[str, ...]
    series: list[np.ndarray]
    labels: list[str]
    header: dict


def read_ts(path) -> TSData:
    """Read a ``.ts`` file without timestamps (``@timeStamps false``): header lines ``@key value``,
    comments ``#``, then one case a line, dimensions separated by ``:``, values by ``,``, ``?`` or
    ``NaN`` for missing, the class label last. Trailing missing values (padding) are dropped.

    Raises:
        ValueError: a malformed file, with the line.
    """
    path = Path(path)
    header, series, labels, in_data = {}, [], [], False
    with open(path, encoding="utf-8", errors="replace") as f:
        for n, raw in enumerate(f, 1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            if not in_data:
                if not line.startswith("@"):
                    raise ValueError(f"{path.name}:{n}: expected a header line '@key value', got {line[:60]!r}")
                key, _, value = line[1:].partition(" ")
                key = key.lower()
                if key == "data":
                    in_data = True
                else:
                    header[key] = value.strip()
                continue
            *dims, label = line.split(":")
            if not dims:
                raise ValueError(f"{path.name}:{n}: expected 'values:...:label', got {line[:60]!r}")
            try:
                cols = [np.array([float("nan") if s.strip() == "?" else float(s) for s in d.split(",")])
                        for d in dims]
            except ValueError as e:
                raise ValueError(f"{path.name}:{n}: not numbers ({e})") from e
            T = max(len(c) for c in cols)
            x = np.full((T, len(cols)), np.nan)
            for j, c in enumerate(cols):
                x[:len(c), j] = c
            keep = np.nonzero(~np.isnan(x).all(1))[0]
            x = x[:keep[-1] + 1] if len(keep) else x[:0]
            if len(x) == 0 or np.isnan(x).any():
                raise ValueError(f"{path.name}:{n}: a case with no values or with missing values inside")
            series.append(x)
            labels.append(label.strip())
    if header.get("timestamps", "false").lower() != "false":
        raise ValueError(f"{path.name}: timestamped .ts files are not supported")
    words = header.get("classlabel", "").split()
    if not words or words[0].lower() != "true":
        raise ValueError(f"{path.name}: expected '@classLabel true <names...>', got {header.get('classlabel')!r}")
    classes = tuple(words[1:])
    if set(labels) - set(classes):
        raise ValueError(f"{path.name}: labels {sorted(set(labels) - set(classes))} not in @classLabel {classes}")
    if len({x.shape[1] for x in series}) > 1:
        raise ValueError(f"{path.name}: cases with different numbers of dimensions")
    return TSData(header.get("problemname", path.stem), classes, series, labels, header)


# the registry's recordings used as sources (motion first; see the module docstring)
AEON_SETS: dict[str, str] = {"basicmotions": "BasicMotions", "gunpoint": "GunPoint",
                             "japanesevowels": "JapaneseVowels"}


def aeon_data_dir() -> Path:
    """The data folder of the installed aeon package (found without importing aeon).

    Raises:
        SourceUnavailable: aeon is not installed, or its wheel has no data folder.
    """
    spec = importlib.util.find_spec("aeon")
    if spec is None or not spec.submodule_search_locations:
        raise SourceUnavailable("aeon is not installed (pip install aeon; its wheel carries the recordings); "
                                "nothing is downloaded")
    for loc in spec.submodule_search_locations:
        d = Path(loc) / "datasets" / "data"
        if d.is_dir():
            return d
    raise SourceUnavailable(f"aeon is installed at {list(spec.submodule_search_locations)} but has no "
                            "datasets/data folder")


def load_aeon(problem: str, part: str) -> TSData:
    """``problem``'s ``TRAIN`` or ``TEST`` file from aeon's installed data."""
    path = aeon_data_dir() / problem / f"{problem}_{part}.ts"
    if not path.is_file():
        raise SourceUnavailable(f"aeon's data has no {path.name} (looked in {path.parent})")
    return read_ts(path)


def chain_split(train: TSData, test: TSData, seed: int, demos_per_class: int = 3, chain: tuple[int, int] = (2, 4),
                max_tests: int | None = None, name: str | None = None) -> Split:
    """The protocol on labelled single-class recordings.

    Demonstrations: ``demos_per_class`` recordings of each class drawn (seeded) from ``train``,
    learned grouped by class in a seeded class order. Test activities: the ``test`` recordings in
    a seeded order, chained ``chain[0]``-``chain[1]`` at a time with no two neighbours of one class
    (so each chains at least two classes), at most ``max_tests`` activities; per-frame labels are
    the recordings' classes. Names: ``TRAIN#i`` / ``TEST#i+TEST#j...`` (case index in the file).
    """
    if demos_per_class < 1 or not 2 <= chain[0] <= chain[1]:
        raise ValueError(f"need demos_per_class >= 1 and 2 <= chain[0] <= chain[1], got {demos_per_class}, {chain}")
    g = np.random.default_rng(np.random.SeedSequence([_AEON_TAG, int(seed)]))
    classes = train.classes
    train_names, train_x, train_y = [], [], []
    for c in g.permutation(len(classes)):
        idx = [i for i, y in enumerate(train.labels) if y == classes[c]]
        if len(idx) < demos_per_class:
            raise ValueError(f"{train.problem}: class {classes[c]!r} has {len(idx)} training cases, "
                             f"fewer than demos_per_class={demos_per_class}")
        for i in sorted(g.choice(idx, demos_per_class, replace=False)):
            train_names.append(f"TRAIN#{i}")
            train_x.append(torch.from_numpy(train.series[i]))
            train_y.append(int(c))
    pool = [int(i) for i in g.permutation(len(test.series))]
    chains = []
    while pool and (max_tests is None or len(chains) < max_tests):
        want, cur = int(g.integers(chain[0], chain[1] + 1)), []
        while len(cur) < want:
            last = test.labels[cur[-1]] if cur else None
            nxt = next((i for i in pool if test.labels[i] != last), None)
            if nxt is None:
                break
            pool.remove(nxt)
            cur.append(nxt)
        if len(cur) < 2:
            break  # only one class left in the pool: the rest is not used
        chains.append(cur)
    tests = [torch.from_numpy(np.concatenate([test.series[i] for i in c])) for c in chains]
    labels = [np.concatenate([np.full(len(test.series[i]), classes.index(test.labels[i])) for i in c])
              for c in chains]
    return Split(actions=classes, train=train_x, train_labels=train_y, tests=tests, test_labels=labels,
                 name=name or f"{train.problem} seed {seed}", train_names=train_names,
                 test_names=["+".join(f"TEST#{i}" for i in c) for c in chains])


def aeon_split(problem: str, seed: int, demos_per_class: int = 3, chain: tuple[int, int] = (2, 4),
               max_tests: int | None = None) -> Split:
    """:func:`chain_split` on one of aeon's installed recordings (``problem`` as its folder is named,
    e.g. ``"BasicMotions"``), in the files' own units.

    Raises:
        SourceUnavailable: aeon or the files are not installed.
    """
    return chain_split(load_aeon(problem, "TRAIN"), load_aeon(problem, "TEST"), seed, demos_per_class, chain,
                       max_tests, name=f"aeon {problem} seed {seed}")
