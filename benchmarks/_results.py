"""Results files: each benchmark writes its figures, with where and how they were measured, to
``benchmarks/results/<name>.json``; ``benchmarks/report.py`` renders the README's figure tables from them.

One call at the end of a benchmark::

    from _results import write_results      # benchmarks/ is on sys.path when run as a script

    write_results("filter", {"rows": rows, "learning": learning})

Importing this module marks the start of the run (time, load average and the git commit the code was read
from), so import it at the top of the script; :func:`start` marks it again for a script that wants the mark
later. The file holds::

    {
      "schema": 1,
      "name": "filter",
      "command": "python benchmarks/filter.py --threads 1",   # as run from the repository root
      "argv": ["benchmarks/filter.py", "--threads", "1"],
      "git": {"commit": "<40 hex>", "dirty": true,            # HEAD at the start of the run; dirty: tracked
              "dirty_files": ["ghdbn_torch/x.py"]},           # code (ghdbn_torch/, benchmarks/, pyproject.toml)
                                                              # differed from it, these files
      "date": "2025-01-01T00:00:00+00:00",                    # UTC, when the file was written
      "duration_s": 12.3,                                     # from the start mark to the write
      "cpu_s": 11.9,                                          # CPU time of the process (all its threads) in
                                                              # that span: cpu_s / duration_s is how many
                                                              # cores it had, on average
      "machine": {"cpu_count": 2, "platform": "...", "python": "3.11.7", "torch": "2.13.0+cpu",
                  "torch_threads": 2,                          # torch.get_num_threads() at the write
                  "load_start": [1.0, 0.8, 0.5],               # os.getloadavg(): 1, 5, 15 min averages
                  "load_end": [1.9, 1.1, 0.6]},
      "figures": {...}                                        # the benchmark's own, plain JSON
    }

Floats that are NaN or infinite become ``null`` (plain JSON); tuples become lists. The write is atomic: a
temporary file in the same folder, then ``os.replace``, so a crash never leaves half a results file.
"""
from __future__ import annotations

import datetime
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["RESULTS_DIR", "ROOT", "SCHEMA", "load_results", "start", "write_results"]

ROOT = Path(__file__).resolve().parent.parent
RESULTS_DIR = ROOT / "benchmarks" / "results"
SCHEMA = 1


CODE = ("ghdbn_torch", "benchmarks", "pyproject.toml", ":(exclude)benchmarks/results")  # what figures depend on


def _cpu_s() -> float:
    """CPU time (user + system, all threads) of this process so far."""
    t = os.times()
    return t.user + t.system


def _loadavg() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except (AttributeError, OSError):  # not on every platform
        return None


def _git() -> dict:
    """HEAD's commit and the tracked code files that differ from it (``None`` values outside a git checkout)."""
    def run(*args):
        return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30)

    try:
        head = run("rev-parse", "HEAD")
        diff = run("diff", "--name-only", "HEAD", "--", *CODE)
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None, "dirty_files": None}
    if head.returncode != 0 or diff.returncode != 0:
        return {"commit": None, "dirty": None, "dirty_files": None}
    files = sorted(diff.stdout.split())
    return {"commit": head.stdout.strip(), "dirty": bool(files), "dirty_files": files}


_start: dict = {}


def start() -> None:
    """Mark the start of the run now (time, load average, git commit); importing the module already did once."""
    _start.update(time=time.perf_counter(), cpu=_cpu_s(), load=_loadavg(), git=_git())


start()


def _argv() -> list[str]:
    """``sys.argv`` with the script's path relative to the repository root where it lies inside it."""
    argv = list(sys.argv)
    if argv and argv[0]:
        script = Path(argv[0]).resolve()
        if script.is_relative_to(ROOT):
            argv[0] = script.relative_to(ROOT).as_posix()
    return argv


def _machine(load_end) -> dict:
    try:
        import torch

        torch_version, threads = torch.__version__, torch.get_num_threads()
    except ImportError:
        torch_version, threads = None, None
    return {"cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "torch": torch_version, "torch_threads": threads, "load_start": _start["load"], "load_end": load_end}


def _plain(x, where: str = "figures"):
    """``x`` as plain JSON values: NaN/inf floats -> None, tuples -> lists, numpy scalars -> Python numbers."""
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: expected string keys, got {type(k).__name__} {k!r}")
            out[k] = _plain(v, f"{where}.{k}")
        return out
    if isinstance(x, (list, tuple)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(x)]
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return x
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        return float(x) if math.isfinite(x) else None
    if hasattr(x, "item") and getattr(x, "shape", None) == ():  # numpy / torch scalar
        return _plain(x.item(), where)
    raise TypeError(f"{where}: expected a plain JSON value (dict, list, str, number, bool, None), "
                    f"got {type(x).__name__}")


def _dumps(x, indent: str = "") -> str:
    """JSON text of plain ``x``: one key per line, lists of scalars and of flat dicts on one line each."""
    def flat(v):
        return not isinstance(v, (dict, list)) or (
            isinstance(v, dict) and not any(isinstance(u, (dict, list)) for u in v.values()))

    inner = indent + " "
    if isinstance(x, dict) and x and not (indent and flat(x)):
        items = [f"{inner}{json.dumps(k, ensure_ascii=False)}: {_dumps(v, inner)}" for k, v in x.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    if isinstance(x, list) and x and not all(flat(v) and not isinstance(v, dict) for v in x):
        return "[\n" + ",\n".join(inner + _dumps(v, inner) for v in x) + "\n" + indent + "]"
    return json.dumps(x, ensure_ascii=False, allow_nan=False)


def write_results(name: str, figures: dict, *, out: str | os.PathLike | None = None) -> Path:
    """Write ``figures`` with the run's command, commit, date and machine to ``benchmarks/results/<name>.json``.

    Args:
        name: the results name (``[a-z0-9_]+``), by convention the script's stem.
        figures: the benchmark's figures, a dict of plain JSON values (numpy/torch scalars are converted).
        out: another path to write to (e.g. a script's ``--out``); default ``RESULTS_DIR / f"{name}.json"``.

    Returns:
        The path written.
    """
    if not isinstance(name, str) or not name or not all(c.isalnum() or c == "_" for c in name) \
            or name != name.lower():
        raise ValueError(f"name: expected lower-case letters, digits and '_', got {name!r}")
    if not isinstance(figures, dict):
        raise TypeError(f"figures: expected a dict, got {type(figures).__name__}")
    doc = {
        "schema": SCHEMA,
        "name": name,
        "command": shlex.join(["python", *_argv()]),
        "argv": _argv(),
        "git": _start["git"],
        "date": datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat(),
        "duration_s": round(time.perf_counter() - _start["time"], 1),
        "cpu_s": round(_cpu_s() - _start["cpu"], 1),
        "machine": _machine(_loadavg()),
        "figures": _plain(figures),
    }
    path = Path(out) if out is not None else RESULTS_DIR / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(_dumps(doc) + "\n")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    shown = path.resolve()
    print(f"results: {shown.relative_to(ROOT) if shown.is_relative_to(ROOT) else shown}")
    return path


def load_results(path: str | os.PathLike) -> dict:
    """Read a results file, checking that it has the fields :func:`write_results` writes."""
    with open(path, encoding="utf-8") as f:
        doc = json.load(f)
    missing = [k for k in ("schema", "name", "command", "git", "date", "machine", "figures")
               if not isinstance(doc, dict) or k not in doc]
    if missing:
        raise ValueError(f"{path}: not a results file (missing {', '.join(missing)})")
    if doc["schema"] != SCHEMA:
        raise ValueError(f"{path}: results schema {doc['schema']!r}, this code reads {SCHEMA}")
    return doc
