"""The API reference is complete: every public name has a docstring, every public module has a page.

Independent of the docs build (which renders what it finds and says nothing of what is missing): the
public names are read at run time from ``ghdbn_torch.__all__`` and each public module's ``__all__``
(a module whose name has no leading underscore), and the pages from the ``::: module`` blocks of
``docs/api/*.md``. ``mkdocs build --strict`` itself runs in ``.ci/run``.
"""
from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import pytest

import ghdbn_torch

ROOT = Path(__file__).resolve().parent.parent
API = ROOT / "docs" / "api"


def public_modules() -> list:
    """``ghdbn_torch`` and every module below it with no ``_``-name in its path (importable here)."""
    found = [ghdbn_torch]
    for info in pkgutil.walk_packages(ghdbn_torch.__path__, "ghdbn_torch."):
        if any(part.startswith("_") for part in info.name.split(".")):
            continue
        try:
            found.append(importlib.import_module(info.name))
        except ImportError as e:  # an optional extra that is not installed: its module cannot be documented here
            pytest.skip(f"{info.name} needs an extra that is not installed ({e})")
    return found


def own_doc(obj) -> str:
    """The docstring ``obj`` carries itself: not a dataclass's or namedtuple's generated ``Name(fields)``."""
    doc = obj.__doc__ if isinstance(obj, type) else inspect.getdoc(obj)
    doc = (doc or "").strip()
    if isinstance(obj, type) and re.fullmatch(rf"{re.escape(obj.__name__)}\(.*\)", doc, flags=re.S):
        return ""
    return doc


def documented_members(cls: type):
    """The public methods and properties ``cls`` defines itself (inherited ones are their class's concern)."""
    for name, member in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(member, (staticmethod, classmethod)):
            member = member.__func__
        if inspect.isfunction(member) or isinstance(member, property):
            yield name, member


def missing_docstrings(modules) -> list[str]:
    missing = []
    for module in modules:
        if not (module.__doc__ or "").strip():
            missing.append(f"{module.__name__} (module)")
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if not (inspect.isclass(obj) or inspect.isfunction(obj) or inspect.ismodule(obj)):
                continue  # constants carry no docstring of their own at run time
            if not own_doc(obj):
                missing.append(f"{module.__name__}.{name}")
            if inspect.isclass(obj):
                missing += [f"{module.__name__}.{name}.{m}" for m, member in documented_members(obj)
                            if not own_doc(member.fget if isinstance(member, property) else member)]
    return sorted(set(missing))


def test_public_names_have_docstrings():
    missing = missing_docstrings(public_modules())
    assert not missing, "public names without a docstring:\n  " + "\n  ".join(missing)


def test_the_check_finds_a_missing_docstring(tmp_path, monkeypatch):
    """The check itself: a module with an undocumented function, class, method or dataclass is reported."""
    (tmp_path / "undocumented_mod.py").write_text(
        '"""A module."""\nfrom dataclasses import dataclass\n__all__ = ["f", "g", "C", "D", "N"]\n'
        'def f():\n    pass\ndef g():\n    """Documented."""\n'
        'class C:\n    """Documented."""\n    def m(self):\n        pass\n    @property\n    def p(self):\n'
        '        return 1\n    def _private(self):\n        pass\n'
        '@dataclass\nclass D:\n    x: int = 0\nN = 3\n', encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("undocumented_mod")
    assert missing_docstrings([module]) == ["undocumented_mod.C.m", "undocumented_mod.C.p", "undocumented_mod.D",
                                            "undocumented_mod.f"]


def test_every_public_module_has_an_api_page():
    """Each public module with an ``__all__`` is rendered by a ``::: module`` block of ``docs/api/`` (the
    command-line modules are documented by the user guide's CLI page instead)."""
    blocks = set()
    for page in API.glob("*.md"):
        blocks |= set(re.findall(r"^::: ([\w.]+)", page.read_text(encoding="utf-8"), flags=re.M))
    assert blocks, f"no ::: blocks under {API}"
    wanted = {m.__name__ for m in public_modules() if hasattr(m, "__all__") and m.__name__.rsplit(".", 1)[-1] != "cli"}
    rendered = {name for name in wanted if name in blocks or any(b.startswith(name + ".") for b in blocks)}
    assert wanted - {"ghdbn_torch"} <= rendered, (f"modules without an API page: {sorted(wanted - rendered)}: add a "
                                          f"'::: module' block to a page of docs/api/")
    unknown = {b for b in blocks if not any(b == m or b.startswith(m + ".") for m in wanted | {"ghdbn_torch._threads"})}
    assert not unknown, f"::: blocks naming no public module: {sorted(unknown)}"


def first_python_block(path: Path) -> str:
    """The first fenced ``python`` block of a Markdown file."""
    found = re.search(r"^```python\n(.*?)^```", path.read_text(encoding="utf-8"), flags=re.S | re.M)
    assert found, f"{path.name} has no python block"
    return found.group(1)


def test_home_page_example_is_the_readme_first_example_and_runs(tmp_path, monkeypatch, capsys):
    """The docs' home page shows the README's first example (which tests/test_packaging.py runs with the core
    alone) verbatim, and it runs as written: six raw-unit demonstrations of three synthetic actions, named
    at learn time, give three XH and name the test's frames after the generator's actions (approach, then hit)."""
    block = first_python_block(ROOT / "docs" / "index.md")
    assert block == first_python_block(ROOT / "README.md")
    monkeypatch.chdir(tmp_path)  # it saves model.ghdbn in the current folder
    scope: dict = {}
    exec(compile(block, "docs/index.md", "exec"), scope)
    model = scope["model"]
    assert model.num_high_states == 3 and sorted(model.high_state_names) == ["approach", "dislocate", "hit"]
    guesses = ast.literal_eval(capsys.readouterr().out.strip().splitlines()[-1])  # the printed names, one per 10 frames
    assert guesses[0] == "approach" and guesses[-1] == "hit"
    assert (tmp_path / "model.ghdbn").is_file()
