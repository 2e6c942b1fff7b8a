"""The ``ghdbn`` command line never ends in a traceback, and its exit codes are those documented.

Reference: the exit-code table of ``ghdbn --help`` (:data:`ghdbn_torch.cli.EXIT_CODES`): 0 success,
1 a failed run (an unexpected error), 2 bad usage or input, 130 interrupted. Every refusal here
is checked for its code, for one ``error:`` line on stderr saying what was wrong, and for the
absence of a traceback; the inputs are built so that what is wrong with them is known.
"""
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from ghdbn_torch import cli
from ghdbn_torch.cli import EXIT_CODES, main
from ghdbn_torch.experiments.recorded import load_recorded

T = 30  # frames of the small recordings below


def _run(argv, capsys) -> tuple[int, str]:
    """``ghdbn argv`` in this process: its exit code (argparse's SystemExit included) and stderr."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:  # argparse: usage errors, --help
        code = e.code
    return code, capsys.readouterr().err


def _refused(argv, capsys, code: int = 2, says: str = "") -> str:
    """Assert ``ghdbn argv`` exits with ``code``, with exactly one ``error:`` line (holding ``says``) and no
    traceback; returns that line."""
    got, err = _run(argv, capsys)
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert got == code, (argv, got, err)
    assert "Traceback" not in err and len(lines) == 1, err
    assert says in lines[0], (says, lines[0])
    return lines[0]


def _tracks(folder, name="t.npz", seed=0):
    """A valid 2-D motion-capture recording of ``T`` frames."""
    rng = np.random.default_rng(seed)
    np.savez(folder / name, hand=rng.normal(size=(T, 2)).cumsum(0), object=rng.normal(size=(T, 2)))
    return name


def _dataset(folder, entries, **extra):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "dataset.json").write_text(json.dumps({"videos": entries, **extra}))
    return folder


def _entry(file, kind="tracks"):
    return {kind: file, "segments": [["approach", 0, T]]}


# ------------------------------------------------------------------------------------------------ exit codes
def test_help_documents_every_exit_code(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "exit codes:" in out and "GHDBN_DEBUG" in out
    for code, what in EXIT_CODES.items():
        assert f"  {code} " in out and what.split()[0] in out
    assert set(EXIT_CODES) == {0, 1, 2, 130}
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    assert "Exit codes: 0 success, 1 failed run, 2 bad usage or input, 130 interrupted" in capsys.readouterr().out


# ------------------------------------------------------------------------------------------------ --out
def _commands(out, video):
    """Every sub-command with ``--out out`` and settings that are otherwise valid."""
    return [["simulate", "--videos", "1", "--out", out], ["demo", "--out", out],
            ["experiment", "recognition", "--out", out], ["imitate", "--trials", "1", "--out", out],
            ["features", video, "--out", out]]


def test_out_naming_an_existing_file_or_folder(tmp_path, capsys):
    file = tmp_path / "taken"
    file.write_text("keep me")
    for argv in _commands(file, tmp_path / "v.mp4")[:4]:  # folders expected
        _refused(argv, capsys, 2, f"--out: expected a folder, but {str(file)!r} is an existing file")
        _refused([*argv[:-1], file / "sub"], capsys, 2, "is not a folder")
    _refused(["features", tmp_path / "v.mp4", "--out", tmp_path], capsys, 2, "--out: expected a file name")
    _refused(["features", tmp_path / "v.mp4", "--out", file / "f.csv"], capsys, 2, "is not a folder")
    _refused(["features", tmp_path / "v.mp4", "--out", tmp_path / "f.txt"], capsys, 2, "must end in .csv, .npy or .pt")
    assert file.read_text() == "keep me" and not (tmp_path / "f.txt").exists()


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root ignores file permissions")
def test_out_under_a_read_only_folder(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        for argv in _commands(locked / "out", tmp_path / "v.mp4"):
            if argv[0] == "features":
                argv[-1] = locked / "f.csv"
            _refused(argv, capsys, 2, "is not writable")
        assert not any(locked.iterdir())
    finally:
        locked.chmod(0o700)


def test_out_checks_without_writing(tmp_path):
    """The checks create nothing, and accept what can be created."""
    assert cli.check_out_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert cli.check_out_file(tmp_path / "c" / "f.csv") == tmp_path / "c" / "f.csv"
    assert list(tmp_path.iterdir()) == []
    for check in (cli.check_out_dir, cli.check_out_file):
        with pytest.raises(ValueError, match="empty path"):
            check("")


# ------------------------------------------------------------------------------------------------ numbers
NEGATIVE = [
    (["simulate", "--noise", "-5"], "--noise"), (["simulate", "--noise", "nan"], "--noise"),
    (["simulate", "--noise", "inf"], "--noise"), (["simulate", "--blur", "-1"], "--blur"),
    (["simulate", "--blur", "1e9"], "--blur"), (["simulate", "--drift", "-0.1"], "--drift"),
    (["simulate", "--drift", "NaN"], "--drift"), (["simulate", "--jpeg", "0"], "--jpeg"),
    (["simulate", "--jpeg", "101"], "--jpeg"), (["simulate", "--videos", "0"], "--videos"),
    (["simulate", "--frames", "-3"], "--frames"), (["simulate", "--seed", "-1"], "--seed"),
    (["simulate", "--seed", str(2**32)], "--seed"), (["simulate", "--noise", "abc"], "--noise"),
    (["demo", "--seed", "-7"], "--seed"), (["experiment", "recognition", "--videos", "7"], "--videos"),
    (["experiment", "recognition", "--smooth", "0"], "--smooth"),
    (["experiment", "recognition", "--epochs", "-1"], "--epochs"),
    (["experiment", "recognition", "--seed", "1.5"], "--seed"),
    (["imitate", "--trials", "0"], "--trials"), (["imitate", "--demos", "-1"], "--demos"),
    (["imitate", "--record", "-1"], "--record"), (["imitate", "--seed", "-2"], "--seed"),
    (["features", "v.mp4", "--objects", "0"], "--objects"),
]


@pytest.mark.parametrize("argv,option", NEGATIVE, ids=[" ".join(a) for a, _ in NEGATIVE])
def test_numbers_out_of_range_are_usage_errors(argv, option, tmp_path, capsys):
    line = _refused([*argv, "--out", tmp_path / "o"], capsys, 2, f"argument {option}: expected")
    assert argv[-1] in line
    assert not (tmp_path / "o").exists()


def test_numbers_at_their_bounds_are_accepted():
    parse = cli.build_parser().parse_args
    a = parse(["simulate", "--out", "o", "--noise", "0", "--blur", "100", "--drift", "0.15", "--jpeg", "1",
               "--seed", str(2**32 - 1), "--frames", "1"])
    assert (a.noise, a.blur, a.drift, a.jpeg, a.seed, a.frames) == (0.0, 100.0, 0.15, 1, 2**32 - 1, 1)
    a = parse(["imitate", "--out", "o", "--record", "0", "--trials", "1"])
    assert (a.record, a.trials) == (0, 1)
    assert parse(["experiment", "recognition", "--out", "o", "--videos", "8"]).videos == 8


# ------------------------------------------------------------------------------------------------ dataset.json
def test_deeply_nested_manifest(tmp_path, capsys):
    (tmp_path / "dataset.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match="nested too deeply"):
        load_recorded(tmp_path)
    _refused(["experiment", "recognition", "--data", tmp_path, "--out", tmp_path / "o", "--quiet"], capsys, 2,
             "nested too deeply")
    assert not (tmp_path / "o").exists(), "a refused data set leaves no empty output folder behind"


def test_paths_stay_inside_the_data_set_folder(tmp_path, capsys):
    outside = tmp_path / "outside"
    outside.mkdir()
    _tracks(outside, "x.npz")
    root = tmp_path / "set"
    root.mkdir()
    _tracks(root, "ok.npz")
    (root / "link.npz").symlink_to(outside / "x.npz")
    (root / "sub").mkdir()
    (root / "sub" / "inner.npz").symlink_to(root / "ok.npz")  # a link that stays inside: fine
    (root / "loop_a").symlink_to(root / "loop_b")
    (root / "loop_b").symlink_to(root / "loop_a")
    _dataset(root, [_entry("sub/inner.npz")])
    assert load_recorded(root).videos[0].features.shape == (T, 3)
    for name, says in [("../outside/x.npz", "leads outside the data set folder"),
                       (str(outside / "x.npz"), "the absolute path"),
                       ("link.npz", "leads outside the data set folder"),
                       ("sub/../../outside/x.npz", "leads outside the data set folder"),
                       ("loop_a", "cannot resolve")]:
        _dataset(root, [_entry("ok.npz"), _entry(name)])
        with pytest.raises(ValueError, match=says):
            load_recorded(root)
        _refused(["experiment", "recognition", "--data", root, "--out", tmp_path / "o", "--quiet"], capsys, 2,
                 "videos[1]")


def test_a_file_of_the_wrong_kind_is_not_quoted(tmp_path, capsys):
    secret = b"SECRET-0123456789 hunter2\n" * 8
    for name in ("clip.mp4", "t.npz", "t.csv"):
        (tmp_path / name).write_bytes(b"\x89" + secret)
    for kind, name in [("video", "clip.mp4"), ("tracks", "t.npz"), ("tracks", "t.csv"), ("features", "t.npz"),
                       ("features", "t.csv")]:
        _dataset(tmp_path, [_entry(name, kind)])
        line = _refused(["experiment", "recognition", "--data", tmp_path, "--out", tmp_path / "o", "--quiet"],
                        capsys, 2, name)
        assert "SECRET" not in line and "x89" not in line and "hunter2" not in line, line
    line = _refused(["features", tmp_path / "clip.mp4", "--out", tmp_path / "f.csv", "--quiet"], capsys, 2,
                    "is not a video")
    assert "SECRET" not in line and "x89" not in line


# ------------------------------------------------------------------------------------------------ the guard
def _fail_with(monkeypatch, exc):
    def boom(*a, **k):
        raise exc
    monkeypatch.setattr("ghdbn_torch.scenes.cli.make_dataset", boom)


def test_unexpected_errors_exit_1_interrupts_130(tmp_path, capsys, monkeypatch):
    argv = ["simulate", "--videos", "1", "--out", tmp_path / "o", "--quiet"]
    monkeypatch.delenv("GHDBN_DEBUG", raising=False)
    _fail_with(monkeypatch, RuntimeError("boom\nsecond line"))
    line = _refused(argv, capsys, 1, "ghdbn simulate: error: RuntimeError: boom second line (set GHDBN_DEBUG=1")
    _fail_with(monkeypatch, MemoryError())
    _refused(argv, capsys, 1, "error: MemoryError (set")
    _fail_with(monkeypatch, PermissionError(13, "Permission denied", "o/x"))
    _refused(argv, capsys, 1, "error: PermissionError: [Errno 13] Permission denied: 'o/x'")
    _fail_with(monkeypatch, ValueError("x" * 5000))  # bad input: its own message, bounded
    line = _refused(argv, capsys, 2, "ghdbn simulate: error: xxx")
    assert len(line) < 1100 and line.endswith(" ...")
    _fail_with(monkeypatch, KeyboardInterrupt())
    code, err = _run(argv, capsys)
    assert code == 130 and err.strip() == "ghdbn simulate: interrupted"
    monkeypatch.setenv("GHDBN_DEBUG", "1")  # debugging: raised as it is
    _fail_with(monkeypatch, RuntimeError("boom"))
    with pytest.raises(RuntimeError, match="boom"):
        main([str(a) for a in argv])
    monkeypatch.setenv("GHDBN_DEBUG", "0")
    _refused(argv, capsys, 1, "RuntimeError: boom")


_PATCHED = """
import sys
import ghdbn_torch.scenes.cli as s
def boom(*a, **k):
    raise {exc}
s.make_dataset = boom
from ghdbn_torch.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("exc,code", [("RuntimeError('boom')", 1), ("KeyboardInterrupt()", 130),
                                      ("ZeroDivisionError('z')", 1)])
def test_exit_codes_of_the_process(exc, code, tmp_path):
    """The codes reach the shell: a real process, a real exit status, and a traceback only when asked."""
    argv = [sys.executable, "-c", _PATCHED.format(exc=exc), "simulate", "--videos", "1", "--out", str(tmp_path)]
    env = {k: v for k, v in os.environ.items() if k != "GHDBN_DEBUG"}
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == code and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("ghdbn simulate: ")
    if code == 1:
        r = subprocess.run(argv, capture_output=True, text=True, timeout=120, env={**env, "GHDBN_DEBUG": "1"})
        assert r.returncode == 1 and "Traceback" in r.stderr and exc.split("(")[0] in r.stderr


def test_a_usage_error_in_a_real_process(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ghdbn_torch.cli", "simulate", "--noise", "-5", "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "ghdbn simulate: error: argument --noise: expected a finite number >= 0, got -5" in r.stderr


# ------------------------------------------------------------------------------------------------ fuzz
def _malformed(tmp_path):
    """(name, dataset.json text or bytes, extra files) of ~30 manifests, each wrong in a known way."""
    ok = _entry("t.npz")
    seg = ok["segments"]
    j = json.dumps
    return [
        ("empty", b"", {}), ("not json", "{videos", {}), ("list", "[]", {}), ("null", "null", {}),
        ("no videos", "{}", {}), ("empty videos", j({"videos": []}), {}), ("videos dict", j({"videos": {}}), {}),
        ("video int", j({"videos": [1]}), {}), ("empty entry", j({"videos": [{}]}), {}),
        ("two kinds", j({"videos": [{"tracks": "t.npz", "video": "t.npz", "segments": seg}]}), {}),
        ("name int", j({"videos": [{"tracks": 5, "segments": seg}]}), {}),
        ("missing file", j({"videos": [_entry("nope.npz")]}), {}),
        ("empty name", j({"videos": [_entry("")]}), {}),
        ("nul in name", j({"videos": [_entry("t\u0000.npz")]}), {}),
        ("no segments", j({"videos": [{"tracks": "t.npz"}]}), {}),
        ("segments str", j({"videos": [{"tracks": "t.npz", "segments": "approach"}]}), {}),
        ("huge stop", j({"videos": [{"tracks": "t.npz", "segments": [["approach", 0, 10**30]]}]}), {}),
        ("float stop", j({"videos": [{"tracks": "t.npz", "segments": [["approach", 0, 1e309]]}]}), {}),
        ("unknown action", j({"videos": [{"tracks": "t.npz", "segments": [["fly", 0, T]]}]}), {}),
        ("huge fps", '{"fps": 1' + "0" * 400 + ', "videos": [' + j(ok) + "]}", {}),
        ("inf fps", j({"fps": 1e999, "videos": [ok]}), {}),
        ("nan speed", '{"still_speed": NaN, "videos": [' + j(ok) + "]}", {}),
        ("too many digits", '{"fps": ' + "9" * 5000 + ', "videos": [' + j(ok) + "]}", {}),
        ("actions unhashable", j({"actions": [[1]], "videos": [ok]}), {}),
        ("actions repeated", j({"actions": ["a", "a"], "videos": [ok]}), {}),
        ("segment unhashable", j({"actions": ["a"], "videos": [{"tracks": "t.npz", "segments": [[[1], 0, T]]}]}),
         {}),
        ("deep dict", '{"a":' * 50_000 + "1" + "}" * 50_000, {}),
        ("binary", bytes(range(256)), {}),
        ("columns int", j({"videos": [{"features": "f.csv", "columns": 3, "segments": seg}]}), {"f.csv": "a,b\n1,2\n"}),
        ("empty npz", j({"videos": [ok]}), {"t.npz": b""}),
        ("complex tracks", j({"videos": [ok]}), {"t.npz": "complex"}),
        ("empty csv", j({"videos": [_entry("t.csv")]}), {"t.csv": b""}),
        ("csv text", j({"videos": [_entry("t.csv")]}), {"t.csv": "hand_x,hand_y,object_x,object_y\na,b,c,d\n"}),
        ("only demos of idle", j({"videos": [{"tracks": "t.npz", "segments": [["idle", 0, T]]}]}), {}),
    ]


def test_fuzz_malformed_inputs_never_traceback(tmp_path, capsys):
    start = time.perf_counter()
    cases = _malformed(tmp_path)
    assert len(cases) >= 30
    for i, (name, text, files) in enumerate(cases):
        root = tmp_path / f"set{i:02d}"
        root.mkdir()
        _tracks(root)
        for fname, content in files.items():
            if content == "complex":
                np.savez(root / fname, hand=np.ones((T, 2), complex), object=np.ones((T, 2)))
            elif isinstance(content, bytes):
                (root / fname).write_bytes(content)
            else:
                (root / fname).write_text(content)
        if isinstance(text, bytes):
            (root / "dataset.json").write_bytes(text)
        else:
            (root / "dataset.json").write_text(text)
        code, err = _run(["experiment", "recognition", "--data", root, "--out", tmp_path / f"o{i}", "--quiet",
                          "--no-baseline", "--no-studies", "--no-figures"], capsys)
        assert code == 2 and "Traceback" not in err, (name, code, err)
        assert sum("error:" in ln for ln in err.splitlines()) == 1, (name, err)
    argvs = [[], ["bogus"], ["simulate"], ["simulate", "--out"], ["experiment"], ["features"],
             ["experiment", "recognition", "--out", tmp_path / "x", "--model", "[]"],
             ["experiment", "recognition", "--out", tmp_path / "x", "--model", '{"eta": "high"}'],
             ["experiment", "recognition", "--out", tmp_path / "x", "--model", '{"nope": 1}'],
             ["experiment", "recognition", "--out", tmp_path / "x", "--order", ","],
             ["experiment", "recognition", "--out", tmp_path / "x", "--data", tmp_path / "missing"],
             ["simulate", "--videos", "9" * 30, "--jpeg", "9" * 30, "--out", tmp_path / "x"],
             ["imitate", "--scene", "3d", "--out", tmp_path / "x"],
             ["features", tmp_path / "missing.mp4", "--out", tmp_path / "f.csv"],
             ["features", tmp_path, "--out", tmp_path / "f.csv"]]
    for argv in argvs:
        code, err = _run(argv, capsys)
        assert code in (1, 2) and "Traceback" not in err, (argv, code, err)
        assert code == 2 or "error:" in err, (argv, err)
    assert time.perf_counter() - start < 60  # typically a few seconds
