"""Packaging: the core works without the optional extras, a missing extra is a clear error, and every import
is declared.

References: ``pyproject.toml`` (the core dependencies and the extras); the installed packages' own metadata
(``importlib.metadata.packages_distributions``: which distribution ships each import name), independent of
the package's table of extras; a Python process in which the optional modules cannot be imported (a
``sys.meta_path`` finder that raises ``ModuleNotFoundError`` for them, as a missing package does).
"""
from __future__ import annotations

import ast
import importlib.metadata as md
import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ghdbn_torch"
#: what the core must do without: every optional import of the package (the extras' top-level modules)
OPTIONAL = ("cv2", "pybullet", "pybullet_data", "pytorch_kinematics", "qibullet", "hmmlearn", "scipy", "sklearn",
            "threadpoolctl", "ray", "aeon")
#: import names read through an installed package's files, not its dependencies: allowed undeclared
UNDECLARED_OK = {"aeon": "installed with --no-deps for its data files only (README); SourceUnavailable without it"}

BLOCKER = textwrap.dedent(f"""
    import importlib.abc, sys
    BLOCKED = {OPTIONAL!r}

    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
            return None

    sys.meta_path.insert(0, Blocker())
""")


def run_without_extras(code: str, *args: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh Python in which none of :data:`OPTIONAL` can be imported."""
    return subprocess.run([sys.executable, "-c", BLOCKER + textwrap.dedent(code), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, check=False)


# ---------------------------------------------------------------------- the core without the extras
def test_the_blocker_blocks():
    r = run_without_extras("""
        for name in BLOCKED:
            try:
                __import__(name)
            except ModuleNotFoundError:
                continue
            raise SystemExit(f"{name} imported")
        import torch, pyro, numpy, safetensors, matplotlib, tqdm  # the core is there
        print("ok")
    """)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


CORE = """
    import json, sys, tempfile, warnings
    from pathlib import Path
    import pkgutil, importlib
    import torch
    import ghdbn_torch
    from ghdbn_torch import GHDBN, single_thread
    from ghdbn_torch.synthetic import synthetic_action
    from ghdbn_torch.inference.pyro_model import pyro_log_likelihood

    g = torch.Generator().manual_seed(0)
    loc, scale = torch.tensor([320.0, 0.0, 1.5]), torch.tensor([80.0, 40.0, 0.5])  # raw units (px, px/s, rad)
    demos = [synthetic_action(k % 3, g, length=40, dtype=torch.float64) * scale + loc for k in range(5)]
    model = GHDBN(3, dtype=torch.float64)
    with single_thread():
        reports = [model.learn(d, name=("approach", "dislocate", "hit")[k % 3]) for k, d in enumerate(demos)]
    many = GHDBN(3, dtype=torch.float64)
    many.learn_many(demos)
    x = demos[1]
    out = {}
    out["H"] = model.num_high_states
    out["names"] = model.high_state_names
    post = model.filter(x)
    out["filter_sums"] = float((post.sum(-1) - 1).abs().max())
    out["smooth_sums"] = float((model.smooth(x).sum(-1) - 1).abs().max())
    ll = model.log_likelihood(x)
    out["ll"] = float(ll)
    out["forward"] = float(model(x))
    out["decode_len"] = int(model.decode(x).high.shape[0])
    out["sample_shape"] = list(model.sample(20, generator=torch.Generator().manual_seed(1)).obs.shape)
    live = model.stream()
    steps = torch.stack([live.step(y) for y in x])
    out["stream_vs_filter"] = float((steps - post).abs().max())
    out["pyro_ll"] = float(pyro_log_likelihood(model, x))
    with tempfile.TemporaryDirectory() as d:
        model.save(Path(d) / "m.ghdbn", key="k")
        back = GHDBN.load(Path(d) / "m.ghdbn", key="k")
    out["load_filter"] = float((back.filter(x) - post).abs().max())
    out["load_names"] = back.high_state_names
    out["many_equal"] = all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), many.state_dict().values())
                            if a.is_floating_point())
    bad = []
    for info in pkgutil.walk_packages(ghdbn_torch.__path__, "ghdbn_torch."):  # every module imports
        try:
            importlib.import_module(info.name)
        except Exception as e:
            bad.append(f"{info.name}: {type(e).__name__}: {e}")
    out["import_errors"] = bad
    out["optional_loaded"] = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    print(json.dumps(out))
"""


def test_the_core_verbs_and_every_module_work_without_the_extras():
    r = run_without_extras(CORE)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["import_errors"] == [] and out["optional_loaded"] == []
    assert out["H"] >= 2 and out["names"][0] == "approach" and out["load_names"] == out["names"]
    assert out["filter_sums"] < 1e-9 and out["smooth_sums"] < 1e-9
    assert out["forward"] == out["ll"] and out["pyro_ll"] == pytest.approx(out["ll"], rel=1e-9, abs=1e-6)
    assert out["stream_vs_filter"] < 1e-9 and out["load_filter"] == 0.0
    assert out["decode_len"] == 40 and out["sample_shape"] == [20, 3]
    assert out["many_equal"]


def test_a_vision_entry_point_names_the_extra_to_install(tmp_path):
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"\0" * 64)  # exists: the first thing that needs OpenCV is reading it
    r = run_without_extras("""
        import sys
        from ghdbn_torch._extras import MissingExtraError
        from ghdbn_torch.vision import track_video
        try:
            track_video(sys.argv[1])
        except MissingExtraError as e:
            assert isinstance(e, ImportError) and e.name == "cv2"
            print(e)
        else:
            raise SystemExit("no error")
    """, str(video))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "pip install 'ghdbn-torch[vision]'" in r.stdout and "opencv" in r.stdout


def test_the_cli_reports_a_missing_extra_in_one_line_with_exit_2(tmp_path):
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"\0" * 64)
    r = run_without_extras("""
        import sys
        from ghdbn_torch.cli import main
        sys.exit(main(sys.argv[1:]))
    """, "features", str(video), "--out", str(tmp_path / "f.csv"))
    lines = [ln for ln in r.stderr.splitlines() if "error:" in ln]
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and len(lines) == 1
    assert lines[0].startswith("ghdbn features: error:") and "pip install 'ghdbn-torch[vision]'" in lines[0]
    r = run_without_extras("""
        import sys
        from ghdbn_torch.cli import main
        sys.exit(main(["--help"]))
    """)
    assert r.returncode == 0 and "features" in r.stdout and "simulate" in r.stdout  # every command is listed


# ---------------------------------------------------------------------- every import declared
def _normal(dist: str) -> str:
    return re.sub(r"[-_.]+", "-", dist).lower()


def _requirement_name(req: str) -> str:
    return _normal(re.match(r"[A-Za-z0-9_.\-]+", req).group(0))


def _declared() -> tuple[set[str], dict[str, set[str]]]:
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = {name: {_requirement_name(r) for r in reqs} for name, reqs in project["optional-dependencies"].items()}
    return {_requirement_name(r) for r in project["dependencies"]}, extras


def _type_checking_only(tree: ast.AST) -> set[int]:
    """Ids of the import nodes under ``if TYPE_CHECKING:`` (never run)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING":
            out |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return out


def package_imports() -> dict[str, set[str]]:
    """Every third-party top-level module the package imports (statements, and the string given to
    ``require``/``lazy_module``/``import_module``/``find_spec``), with the files that import it."""
    std = set(sys.stdlib_module_names)
    found: dict[str, set[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        skip = _type_checking_only(tree)
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
                  and isinstance(node.args[0].value, str)
                  and getattr(node.func, "id", getattr(node.func, "attr", None)) in
                  ("require", "lazy_module", "import_module", "find_spec")):
                names = [node.args[0].value]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in std and top != "ghdbn_torch":
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def test_every_imported_package_is_declared_in_pyproject():
    core, extras = _declared()
    shipped_by = md.packages_distributions()  # import name -> distributions, from the installed metadata
    runtime = core | set().union(*(deps for name, deps in extras.items() if name not in ("test", "docs")))
    found = package_imports()
    assert {"torch", "pyro", "numpy", "safetensors", "cv2", "hmmlearn"} <= set(found)  # the walk sees imports
    missing = {}
    for top, files in found.items():
        if top in UNDECLARED_OK:
            continue
        dists = {_normal(d) for d in shipped_by.get(top, [])}
        assert dists, f"{top} (imported by {sorted(files)}) is not installed here, so its distribution is unknown"
        if not dists & runtime:
            missing[top] = (sorted(dists), sorted(files))
    assert not missing, f"imported but declared neither as a dependency nor in an extra: {missing}"


def test_the_core_dependencies_are_the_documented_six_and_the_extras_hold_the_rest():
    core, extras = _declared()
    assert core == {"torch", "pyro-ppl", "numpy", "safetensors", "matplotlib", "tqdm"}
    assert {"opencv-python-headless"} <= extras["vision"]
    assert {"pybullet", "pytorch-kinematics", "qibullet"} <= extras["robot"]
    assert {"hmmlearn", "scipy"} <= extras["experiments"] and {"ray"} <= extras["scale"]
    from ghdbn_torch._extras import EXTRAS

    for module, (dist, extra) in EXTRAS.items():  # the error messages name an extra that brings the module
        assert _normal(dist) in extras[extra], (module, dist, extra)
    shipped_by = md.packages_distributions()
    for module, (dist, _) in EXTRAS.items():
        if module in shipped_by:
            assert _normal(dist) in {_normal(d) for d in shipped_by[module]}, (module, dist)


def test_the_readme_test_command_is_the_ci_one():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    commands = [ln.strip() for ln in readme.splitlines() if "python -m pytest" in ln and "pip install" in ln]
    assert len(commands) == 1, commands
    assert commands[0] in ci


def test_the_readme_first_example_runs_on_raw_features_with_the_core_alone(tmp_path):
    """The first Python block of the README, run as it is (in an empty folder) where no extra is installed."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"```python\n(.*?)```", readme, re.S).group(1)
    assert "GHDBN(obs_dim=3)" in block and "standardis" not in block.split("#")[0]
    script = tmp_path / "first_example.py"
    script.write_text(BLOCKER + block)
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                       check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "XH 0 'approach'" in r.stdout and (tmp_path / "model.ghdbn").is_file()
    guesses = ast.literal_eval(r.stdout.strip().splitlines()[-1])  # the printed names, one per 10 frames
    assert guesses[0] == "approach" and guesses[-1] == "hit"


def test_the_readme_commands_install_what_they_run():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    bash = re.findall(r"```bash\n(.*?)```", readme, re.S)
    demo = [c for c in bash if "ghdbn demo" in c]
    assert len(demo) == 1 and re.search(r"\.\[[^\]]*vision[^\]]*experiments[^\]]*\]", demo[0])  # videos + baseline
    tests = [c for c in bash if "pytest" in c]
    assert len(tests) == 1 and ".[all,test]" in tests[0]
    assert any(c.strip() == "pip install -e ." for c in bash)  # the model alone: the core
