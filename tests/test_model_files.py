"""Model files: the digest covers header and tensors, every invariant is checked on load, signing with a key,
durable saves with the user's umask, clear errors for bad paths, and older versions still read."""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from ghdbn_torch import GHDBN
from ghdbn_torch.models import io
from ghdbn_torch.synthetic import synthetic_action


@pytest.fixture(scope="module")
def small():
    """A small learned float64 model (D = 2), learned from two short demonstrations."""
    g = torch.Generator().manual_seed(0)
    model = GHDBN(2, dtype=torch.float64)
    for k in range(2):
        model.learn(synthetic_action(k, g, dim=2, length=40, dtype=torch.float64))
    assert model.num_high_states >= 1 and model.num_low_states >= 4
    return model


@pytest.fixture()
def saved(small, tmp_path):
    path = tmp_path / "m.ghdbn"
    small.save(path)
    return path


def same_state(a: GHDBN, b: GHDBN) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(sa[k].dtype == sb[k].dtype and torch.equal(sa[k], sb[k]) for k in sa)


def read(path) -> tuple[dict, dict]:
    with safe_open(str(path), framework="pt") as f:
        return dict(f.metadata()), {k: f.get_tensor(k) for k in f.keys()}


def rewrite(src, dst, change=None, key=None) -> Path:
    """Write ``dst``: the file ``src`` after ``change(meta, config, tensors)`` (which edits them in place),
    with a correct version 3 digest (and, with ``key``, signature) recomputed, as someone editing it would."""
    meta, tensors = read(src)
    text = meta["config"]
    config = json.loads(text)
    if change is not None:
        change(meta, config, tensors)
    if meta["config"] == text:  # else the change wrote the config text itself
        meta["config"] = json.dumps(config, sort_keys=True)
    meta.pop(io._SHA, None)
    meta.pop(io._HMAC, None)
    if key is not None:
        meta[io._HMAC] = io._content_digest(meta, tensors, key)
    meta[io._SHA] = io._content_digest(meta, tensors)
    save_file(tensors, str(dst), metadata=meta)
    return Path(dst)


# ---------------------------------------------------------------------- the digest covers everything
def raw_parts(path) -> tuple[dict, bytes]:
    """The safetensors header (JSON) and data section, parsed by hand from the file's bytes."""
    data = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    return json.loads(data[8:8 + n]), data[8 + n:]


def reference_digest(path, key: bytes | None = None) -> str:
    """The version 3 digest recomputed from the raw bytes of the file, following the documented layout
    (independent of torch and safetensors' reader)."""
    header, body = raw_parts(path)
    meta = header.pop("__metadata__")
    h = hmac.new(key, digestmod=hashlib.sha256) if key else hashlib.sha256()
    skip = {"sha256", "hmac_sha256"} if key else {"sha256"}

    def field(b):
        h.update(len(b).to_bytes(8, "big") + b)

    names = {"F64": "torch.float64", "F32": "torch.float32", "BOOL": "torch.bool"}
    field(b"ghdbn-torch model file, digest of version 3")
    items = sorted((k, v) for k, v in meta.items() if k not in skip)
    field(str(len(items)).encode())
    for k, v in items:
        field(k.encode())
        field(v.encode())
    field(str(len(header)).encode())
    for name in sorted(header):
        info = header[name]
        start, end = info["data_offsets"]
        field(name.encode())
        field(f"{names[info['dtype']]}|{tuple(info['shape'])}".encode())
        h.update((end - start).to_bytes(8, "big") + body[start:end])
    return h.hexdigest()


def test_version_4_digest_is_over_the_whole_content(saved):
    header, _ = raw_parts(saved)
    meta = header["__metadata__"]
    assert meta["format_version"] == "4" and set(meta) == {"format", "format_version", "config", "dtype",
                                                           "high_state_names", "sha256"}
    assert meta["sha256"] == reference_digest(saved)
    assert io.file_info(saved)["signed"] is False and io.file_info(saved)["format_version"] == 4


@pytest.mark.parametrize("field,value", [
    ("config", lambda c: json.dumps(dict(json.loads(c), eta=0.002), sort_keys=True)),  # a valid, other model
    ("config", lambda c: json.dumps(dict(json.loads(c), prob_floor=0.2), sort_keys=True)),
    ("dtype", lambda d: "float32"),
    ("format_version", lambda v: "2"),
])
def test_an_edited_header_fails_the_digest(saved, tmp_path, field, value):
    meta, tensors = read(saved)
    meta[field] = value(meta[field])
    save_file(tensors, str(tmp_path / "edited"), metadata=meta)
    with pytest.raises(ValueError, match="integrity check"):
        GHDBN.load(tmp_path / "edited")


def test_every_header_bit_flip_is_refused(small, tmp_path):
    """Single-bit flips over the whole header (each byte once, and all 8 bits of every 8th byte) and a sample
    of the tensor bytes: each load raises ValueError naming the file, none loads, none raises anything else."""
    path = tmp_path / "m.ghdbn"
    small.save(path)
    data = path.read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    bits = {8 * i + i % 8 for i in range(8 + n)} | {8 * i + b for i in range(0, 8 + n, 8) for b in range(8)}
    rng = np.random.default_rng(0)
    bits |= {int(b) for b in rng.integers(8 * (8 + n), 8 * len(data), 200)}
    flipped = tmp_path / "flipped"
    flipped.write_bytes(data)
    kinds = {}
    with open(flipped, "r+b", buffering=0) as f:  # flipped in place: rewriting the file each time is slow
        for bit in sorted(bits):
            f.seek(bit // 8)
            f.write(bytes([data[bit // 8] ^ (1 << (bit % 8))]))
            with pytest.raises(ValueError) as e:
                GHDBN.load(flipped)
            f.seek(bit // 8)
            f.write(data[bit // 8:bit // 8 + 1])
            assert str(flipped) in str(e.value)
            kind = str(e.value).split(": ")[0].split(" (")[0].replace(repr(str(flipped)), "F")
            kinds[kind] = kinds.get(kind, 0) + 1
    assert flipped.read_bytes() == data and same_state(GHDBN.load(flipped), small)
    assert len(bits) > 4000
    assert kinds["F failed its integrity check"] > 500  # flips safetensors still parses reach the digest
    assert kinds["F is not a readable ghdbn-torch model file"] > 500  # its parse errors are ValueErrors too


# ---------------------------------------------------------------------- invariants, with a valid digest
def test_the_rewrite_helper_writes_files_that_load(saved, small, tmp_path):
    back = GHDBN.load(rewrite(saved, tmp_path / "same"))
    assert same_state(back, small) and back.config == small.config


def _first_non_edge(adj: torch.Tensor) -> tuple[int, int]:
    off = ~(adj | torch.eye(adj.shape[0], dtype=torch.bool))
    i, j = off.nonzero()[0].tolist()
    return i, j


def _set(name, fn):
    def change(meta, config, tensors):
        tensors[name] = fn(tensors[name].clone())
    return change


def _at(index, value):
    def fn(t):
        t[index] = value
        return t
    return fn


def _scale_row(t):
    t[(0,) * (t.ndim - 1)] *= 1.5
    return t


def _off_edge(meta, config, tensors):
    t = tensors["low_trans"].clone()
    i, j = _first_non_edge(tensors["itm.adjacency"])
    t[0, i, j] = 0.25 * t[0, i, i]  # moved from the self loop: the row still sums to 1, all in [0, 1]
    t[0, i, i] *= 0.75
    tensors["low_trans"] = t


def _asymmetric(t):
    t[0, 0, 1] += 0.3
    return t


def _not_pd(t):
    t[0] = torch.tensor([[1.0, 2.0], [2.0, 1.0]], dtype=t.dtype)  # symmetric, eigenvalues 3 and -1
    return t


def _one_sided_edge(meta, config, tensors):
    adj = tensors["itm.adjacency"].clone()
    i, j = _first_non_edge(adj)
    adj[i, j] = True
    tensors["itm.adjacency"] = adj


def _self_loop(t):
    t[0, 0] = True
    return t


def _byte_two(t):
    u = t.view(torch.uint8).clone()
    u[0, 0] = 2
    return u.view(torch.bool)


def _config(**changes):
    def change(meta, config, tensors):
        config.update(changes)
    return change


def _meta(**changes):
    def change(meta, config, tensors):
        meta.update(changes)
    return change


def _grow(name, dim):
    def fn(t):
        pad = list(t.shape)
        pad[dim] = 1
        return torch.cat([t, torch.full(pad, 0.5, dtype=t.dtype)], dim)
    return _set(name, fn)


def _drop(name):
    def change(meta, config, tensors):
        del tensors[name]
    return change


def _extra(meta, config, tensors):
    tensors["surprise"] = torch.zeros(2, dtype=torch.float64)


def _raw_config(text):
    """Replace the config JSON with ``text`` itself."""
    def change(meta, config, tensors):
        meta["config"] = text
    return change


VIOLATIONS = [
    ("nan", _set("low_trans", _at((0, 0, 0), float("nan"))), r"low_trans is not finite"),
    ("inf node", _set("itm.nodes", _at((1, 0), float("inf"))), r"itm.nodes is not finite"),
    ("nan scale", _set("feature_loc", _at(0, float("nan"))), r"feature_loc is not finite"),
    ("negative prob", _set("end_low", _at((0, 0), -0.1)), r"end_low holds probabilities outside \[0, 1\]"),
    ("end above 1", _set("end_high", _at(0, 1.5)), r"end_high holds probabilities outside \[0, 1\]"),
    ("high_init row", _set("high_init", lambda t: t * 0.5), r"high_init has rows that do not sum to 1"),
    ("high_trans row", _set("high_trans", _scale_row), r"high_trans has rows that do not sum to 1"),
    ("low_init row", _set("low_init", _scale_row), r"low_init has rows that do not sum to 1"),
    ("low_trans row", _set("low_trans", lambda t: t * 0.9), r"low_trans has rows that do not sum to 1"),
    ("off edges", _off_edge, r"low_trans gives probability to XL moves off the ITM's edges"),
    ("asymmetric cov", _set("scaled_covariances", _asymmetric), r"scaled_covariances\[0\] is not symmetric"),
    ("non-PD cov", _set("scaled_covariances", _not_pd), r"scaled_covariances\[0\] is not positive definite"),
    ("asymmetric ITM", _one_sided_edge, r"itm.adjacency is not symmetric"),
    ("ITM self loop", _set("itm.adjacency", _self_loop), r"itm.adjacency has self loops"),
    ("ITM not bool", _set("itm.adjacency", lambda t: t.to(torch.uint8)), r"itm.adjacency is stored as uint8"),
    ("ITM byte 2", _set("itm.adjacency", _byte_two), r"itm.adjacency holds bytes other than 0 and 1"),
    ("negative count", _set("cov_count", _at(0, -1.0)), r"cov_count holds negative counts"),
    ("negative evidence", _set("evidence_occupancy", _at((0, 1), -0.5)), r"evidence_occupancy holds negative counts"),
    ("evidence shape", _grow("evidence_occupancy", 1), r"evidence_occupancy has shape"),
    ("scale zero", _set("feature_scale", _at(0, 0.0)), r"feature_scale is not positive"),
    ("scale negative", _set("feature_scale", _at(1, -2.0)), r"feature_scale is not positive"),
    ("L mismatch", _grow("low_init", 1), r"low_init has shape \(\d+, \d+\), expected"),
    ("D mismatch", _grow("itm.nodes", 1), r"itm.nodes has shape \(\d+, 3\), expected \(\d+, 2\)"),
    ("H mismatch", _grow("end_high", 0), r"end_high has shape"),
    ("scaling D", _grow("feature_scale", 0), r"feature_scale has shape \(3,\), expected \(2,\)"),
    ("tensor dtype", _set("high_init", lambda t: t.float()), r"high_init is stored as float32, expected float64"),
    ("scaling dtype", _set("feature_loc", lambda t: t.float()), r"feature_loc is stored as float32, expected float64"),
    ("missing tensor", _drop("low_trans"), r"low_trans"),
    ("extra tensor", _extra, r"surprise"),
    ("header dtype", _meta(dtype="float6"), r"dtype 'float6' is not one of"),
    ("header field", _meta(comment="hello"), r"unknown fields \['comment'\]"),
    ("config str", _config(eta="0.001"), r"config setting 'eta' is \"0.001\", expected a number"),
    ("config nan", _config(e_max=float("nan")), r"config setting 'e_max' is NaN, expected a number \(not NaN\)"),
    ("config int", _config(obs_dim=2.0), r"config setting 'obs_dim' is 2.0, expected an int"),
    ("config bool", _config(voting=1), r"config setting 'voting' is 1, expected a bool"),
    ("config cap", _config(max_high_states=2.5), r"config setting 'max_high_states' is 2.5, expected an int or null"),
    ("config list", _config(feature_mean="abc"), r"config setting 'feature_mean' .* a list of numbers or null"),
    ("config unknown", _config(bogus=3), r"bogus"),
    ("config value", _config(eta_schedule="sometimes"), r"eta_schedule"),
    ("config scaling", _config(scaling="none"), r"scaling is 'none' but feature_loc/feature_scale are not 0/1"),
    ("config fixed", _config(scaling="fixed", feature_mean=[0.0, 0.0], feature_std=[1.0, 1.0]),
     r"scaling is 'fixed' but feature_loc/feature_scale differ"),
    ("config not JSON", _raw_config("{'eta': 1"), r"its config is not JSON"),
    ("config not object", _raw_config("[1, 2]"), r"its config is a JSON list, not an object"),
    ("config deep", _raw_config("[" * 100000 + "]" * 100000), r"its config is not JSON"),
]


@pytest.mark.parametrize("change,message", [v[1:] for v in VIOLATIONS], ids=[v[0] for v in VIOLATIONS])
def test_a_broken_invariant_is_refused_even_with_a_valid_digest(saved, tmp_path, change, message):
    dst = rewrite(saved, tmp_path / "broken", change)
    with pytest.raises(ValueError, match=message) as e:
        GHDBN.load(dst)
    assert str(dst) in str(e.value) and "invalid ghdbn-torch model" in str(e.value)


def test_an_untrained_model_round_trips(tmp_path):
    m = GHDBN(4, scaling="fixed", feature_mean=[1.0, 2.0, 3.0, 4.0], feature_std=[1.0, 0.5, 2.0, 3.0])
    m.save(tmp_path / "empty")
    back = GHDBN.load(tmp_path / "empty")
    assert back.num_high_states == 0 and same_state(back, m) and back.config == m.config


def test_save_refuses_a_model_that_breaks_an_invariant(small, tmp_path):
    m = GHDBN(2, dtype=torch.float64)
    m.load_state_dict(small.state_dict())
    m.low_trans[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="refusing to save .*low_trans is not finite"):
        m.save(tmp_path / "bad")
    m.low_trans.copy_(small.low_trans)
    m.config["eta"] = float("nan")
    with pytest.raises(ValueError, match="refusing to save .*'eta'"):
        m.save(tmp_path / "bad")
    assert list(tmp_path.iterdir()) == []


def test_row_tolerance_follows_the_dtype(small, tmp_path):
    """A float32 model's rows may be off by float32 rounding, a float64 model's only by float64 rounding."""
    m32 = GHDBN(2, dtype=torch.float32)
    m32.load_state_dict(small.state_dict())
    m32.low_init[0] = m32.low_init[0] * (1 + 4e-7)  # a few float32 ulps
    assert io.model_problems(m32) == []
    m64 = GHDBN(2, dtype=torch.float64)
    m64.load_state_dict(small.state_dict())
    m64.low_init[0] = m64.low_init[0] * (1 + 4e-7)
    assert any("low_init has rows" in p for p in io.model_problems(m64))


# ---------------------------------------------------------------------- signing
def test_signed_files(small, tmp_path):
    path = tmp_path / "signed.ghdbn"
    small.save(path, key="s3cret")
    meta, _ = read(path)
    assert meta["hmac_sha256"] == reference_digest(path, b"s3cret")
    assert meta["sha256"] == reference_digest(path), "the plain digest also covers the signature"
    assert io.file_info(path)["signed"] is True
    assert same_state(GHDBN.load(path, key=b"s3cret"), small)  # str and bytes keys are the same key
    assert same_state(GHDBN.load(path), small)  # without a key: checked on its SHA-256 digest alone
    with pytest.raises(ValueError, match="failed its signature check"):
        GHDBN.load(path, key="other")
    unsigned = tmp_path / "unsigned.ghdbn"
    small.save(unsigned)
    with pytest.raises(ValueError, match="is not signed"):
        GHDBN.load(unsigned, key="s3cret")
    # someone without the key edits the file and recomputes the plain digest: only the key catches it
    edited = rewrite(path, tmp_path / "edited", _config(prob_floor=0.2))
    meta, tensors = read(edited)
    meta["hmac_sha256"] = read(path)[0]["hmac_sha256"]
    del meta["sha256"]
    meta["sha256"] = io._content_digest(meta, tensors)
    save_file(tensors, str(edited), metadata=meta)
    assert GHDBN.load(edited).config["prob_floor"] == 0.2
    with pytest.raises(ValueError, match="failed its signature check"):
        GHDBN.load(edited, key="s3cret")
    stripped = rewrite(path, tmp_path / "stripped")  # signature removed, digest recomputed
    assert io.file_info(stripped)["signed"] is False
    with pytest.raises(ValueError, match="is not signed"):
        GHDBN.load(stripped, key="s3cret")
    assert same_state(GHDBN.load(rewrite(path, tmp_path / "resigned", key=b"s3cret"), key="s3cret"), small)


@pytest.mark.parametrize("key,err", [(b"", ValueError), ("", ValueError), (123, TypeError), ([1], TypeError)])
def test_bad_keys(small, saved, tmp_path, key, err):
    with pytest.raises(err, match="key"):
        small.save(tmp_path / "k", key=key)
    with pytest.raises(err, match="key"):
        GHDBN.load(saved, key=key)
    assert not (tmp_path / "k").exists()


# ---------------------------------------------------------------------- saving
@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077, 0o002, 0o222])
def test_saved_files_get_the_users_umask(small, tmp_path, umask):
    old = os.umask(umask)
    try:
        small.save(tmp_path / "m.ghdbn")
        small.save(tmp_path / "m.ghdbn")  # replacing a file too
        assert os.umask(umask) == umask, "saving leaves the umask as it was"
    finally:
        os.umask(old)
    assert (tmp_path / "m.ghdbn").stat().st_mode & 0o777 == 0o666 & ~umask
    assert same_state(GHDBN.load(tmp_path / "m.ghdbn"), small)


@pytest.mark.parametrize("error", [OSError("disk full"), KeyboardInterrupt()])
def test_no_temporary_file_is_left_after_a_failed_save(small, saved, monkeypatch, error):
    before = saved.read_bytes()
    stale = saved.parent / (saved.name + ".killed.tmp")
    stale.write_bytes(b"a killed save's leftover")  # not ours to delete

    def broken(tensors, filename, metadata=None):
        Path(filename).write_bytes(b"half a model")
        raise error

    monkeypatch.setattr("ghdbn_torch.models.io.save_file", broken)
    with pytest.raises(type(error)):
        small.save(saved)
    assert saved.read_bytes() == before
    assert sorted(p.name for p in saved.parent.iterdir()) == sorted([saved.name, stale.name])


def test_save_fsyncs_the_file_before_the_rename_and_the_folder_after(small, tmp_path, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        st = os.fstat(fd)
        events.append(("fsync", st.st_ino, st.st_size))
        real_fsync(fd)

    def replace(src, dst):
        events.append(("replace", Path(src).name, Path(dst).name))
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    path = tmp_path / "m.ghdbn"
    small.save(path)
    kinds = [e[0] for e in events]
    assert kinds == ["fsync", "replace", "fsync"], events
    assert events[0][1] == path.stat().st_ino and events[0][2] == path.stat().st_size, "the file itself, complete"
    assert events[2][1] == tmp_path.stat().st_ino, "then its folder"
    src, dst = events[1][1], events[1][2]
    assert dst == "m.ghdbn" and src.startswith("m.ghdbn.") and src.endswith(".tmp")


@pytest.mark.parametrize("path,err,msg", [
    ("", ValueError, "empty"),
    (123, TypeError, "str or os.PathLike"),
    (None, TypeError, "str or os.PathLike"),
    (b"m.ghdbn", TypeError, "str or os.PathLike"),
    ("folder/", ValueError, "is a folder"),
    ("a\0b", ValueError, "NUL"),
])
def test_bad_paths(small, path, err, msg):
    with pytest.raises(err, match=msg):
        small.save(path)
    with pytest.raises(err, match=msg):
        GHDBN.load(path)


def test_a_folder_is_not_a_model_file(small, saved, tmp_path):
    with pytest.raises(ValueError, match="is a folder"):
        small.save(tmp_path)
    with pytest.raises(ValueError, match="is a folder"):
        GHDBN.load(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.ghdbn"]

    class Where(os.PathLike):
        def __fspath__(self):
            return str(saved)

    assert same_state(GHDBN.load(Where()), small)


# ---------------------------------------------------------------------- older versions
def as_version_2(src, dst, change=None) -> Path:
    """A version 2 file of the same model: the header without the v3 digest, the tensors' digest."""
    meta, tensors = read(src)
    meta = {k: meta[k] for k in ("format", "config", "dtype")}
    if change is not None:
        change(meta, tensors)
    meta.update(format_version="2", sha256=io._digest(tensors))
    save_file(tensors, str(dst), metadata=meta)
    return Path(dst)


def test_version_2_files_still_load_and_are_checked(small, saved, tmp_path):
    assert same_state(GHDBN.load(as_version_2(saved, tmp_path / "v2")), small)
    assert io.file_info(tmp_path / "v2")["format_version"] == 2
    with pytest.raises(ValueError, match="version 2 file, which cannot be signed"):
        GHDBN.load(tmp_path / "v2", key="k")
    # the header is not covered by a version 2 digest, but a damaged one is still refused, as a ValueError
    with pytest.raises(ValueError, match="dtype 'float6'"):
        GHDBN.load(as_version_2(saved, tmp_path / "d", lambda m, t: m.update(dtype="float6")))
    with pytest.raises(ValueError, match="config is not JSON"):
        GHDBN.load(as_version_2(saved, tmp_path / "c", lambda m, t: m.update(config=m["config"][:-1])))
    with pytest.raises(ValueError, match="config setting 'eta'"):
        GHDBN.load(as_version_2(saved, tmp_path / "e", lambda m, t: m.update(
            config=json.dumps(dict(json.loads(m["config"]), eta=None)))))
    with pytest.raises(ValueError, match="not positive definite"):
        GHDBN.load(as_version_2(saved, tmp_path / "p", lambda m, t: t.update(
            scaled_covariances=_not_pd(t["scaled_covariances"].clone()))))
    tensors = read(tmp_path / "v2")[1]
    tensors["low_trans"] = tensors["low_trans"].clone()
    tensors["low_trans"][0, 0, 0] += 1.0
    damaged = tmp_path / "damaged"
    save_file(tensors, str(damaged), metadata=read(tmp_path / "v2")[0])
    with pytest.raises(ValueError, match="integrity check"):
        GHDBN.load(damaged)


# ---------------------------------------------------------------------- action names, saved with the model
def names_state(model):
    return model.high_state_names, {k: v.clone() for k, v in model.state_dict().items()}


def test_name_high_state_sets_names_and_refuses_bad_input_unchanged(small):
    m = GHDBN(2, dtype=torch.float64)
    m.load_state_dict(small.state_dict())
    H = m.num_high_states
    assert m.high_state_names == [None] * H
    m.name_high_state(0, "approach")
    assert m.high_state_names == ["approach"] + [None] * (H - 1)
    before, state = names_state(m)
    for h, name, err in [(H, "x", ValueError), (-1, "x", ValueError), (True, "x", TypeError), (0.0, "x", TypeError),
                         ("0", "x", TypeError), (0, 3, TypeError), (0, b"x", TypeError), (0, "", ValueError),
                         (0, "  ", ValueError), (0, "x" * 201, ValueError), (0, "\ud800", ValueError)]:
        with pytest.raises(err):
            m.name_high_state(h, name)
        assert m.high_state_names == before and same_state_dict(m.state_dict(), state)
    m.name_high_state(0, None)
    assert m.high_state_names == [None] * H
    m.high_state_names.append("not kept")  # a copy: the model's list is not the caller's
    assert len(m.high_state_names) == H


def same_state_dict(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_names_round_trip_through_the_file_and_its_header(small, tmp_path):
    m = GHDBN(2, dtype=torch.float64)
    m.load_state_dict(small.state_dict())
    H = m.num_high_states
    want = ["approche ✋"] + [None] * (H - 1)
    m.name_high_state(0, want[0])
    m.save(tmp_path / "n.ghdbn")
    header, _ = raw_parts(tmp_path / "n.ghdbn")
    assert json.loads(header["__metadata__"]["high_state_names"]) == want  # plain JSON in the header
    back = GHDBN.load(tmp_path / "n.ghdbn")
    assert back.high_state_names == want and same_state(back, m)
    assert io.file_info(tmp_path / "n.ghdbn")["high_state_names"] == want
    assert repr(want[0]) in back.summary() and "names=" in repr(back)
    # the digest and the signature cover the names
    meta, tensors = read(tmp_path / "n.ghdbn")
    meta["high_state_names"] = json.dumps(["dislocate"] + [None] * (H - 1))
    save_file(tensors, str(tmp_path / "edited"), metadata=meta)
    with pytest.raises(ValueError, match="integrity check"):
        GHDBN.load(tmp_path / "edited")
    m.save(tmp_path / "s.ghdbn", key="k")
    forged = rewrite(tmp_path / "s.ghdbn", tmp_path / "forged", lambda meta, c, t: meta.update(
        high_state_names=json.dumps(["dislocate"] + [None] * (H - 1))), key=b"another key")
    with pytest.raises(ValueError, match="signature check"):
        GHDBN.load(forged, key="k")
    assert GHDBN.load(tmp_path / "s.ghdbn", key="k").high_state_names == want


@pytest.mark.parametrize("names,message", [
    (lambda H: "[", "not JSON"),
    (lambda H: json.dumps([None] * (H + 1)), "JSON list of"),
    (lambda H: json.dumps({"0": "a"}), "JSON list of"),
    (lambda H: json.dumps([3] + [None] * (H - 1)), "must be a str"),
    (lambda H: json.dumps([""] + [None] * (H - 1)), "non-empty"),
])
def test_malformed_names_with_a_valid_digest_are_refused(saved, small, tmp_path, names, message):
    H = small.num_high_states
    bad = rewrite(saved, tmp_path / "bad", lambda meta, c, t: meta.update(high_state_names=names(H)))
    with pytest.raises(ValueError, match=message) as e:
        GHDBN.load(bad)
    assert "invalid ghdbn-torch model" in str(e.value)


def test_a_version_3_file_loads_unnamed_and_refuses_a_names_field(saved, small, tmp_path):
    def v3(meta, config, tensors):
        meta["format_version"] = "3"
        meta.pop("high_state_names")

    back = GHDBN.load(rewrite(saved, tmp_path / "v3", v3))
    assert same_state(back, small) and back.high_state_names == [None] * small.num_high_states
    assert io.file_info(tmp_path / "v3")["format_version"] == 3
    assert io.file_info(tmp_path / "v3")["high_state_names"] is None
    with pytest.raises(ValueError, match="unknown fields"):  # version 3 had no names field
        GHDBN.load(rewrite(saved, tmp_path / "v3n", lambda meta, c, t: meta.update(format_version="3")))


def test_a_state_dict_from_before_the_names_loads_unnamed(small):
    state = {k: v for k, v in small.state_dict().items() if k != "_extra_state"}
    m = GHDBN(2, dtype=torch.float64)
    m.load_state_dict(state)  # strict: the missing names are filled in, unnamed
    assert m.high_state_names == [None] * small.num_high_states
    assert same_state_dict({k: v for k, v in m.state_dict().items() if k != "_extra_state"}, state)


def test_saved_scaling_is_used_after_load_on_raw_features(tmp_path):
    """Raw features far from the origin, in units far from 1: the loaded model standardises them itself and
    filters them exactly as the model that was saved; a model without the saved scaling does not."""
    g = torch.Generator().manual_seed(3)
    loc, scale = torch.tensor([640.0, -20.0, 5e4]), torch.tensor([120.0, 0.5, 3e3])
    m = GHDBN(3)
    for k in range(3):
        m.learn(synthetic_action(k, g, length=50) * scale + loc, name=("approach", "dislocate", "hit")[k])
    m.save(tmp_path / "raw.ghdbn")
    back = GHDBN.load(tmp_path / "raw.ghdbn")
    raw = synthetic_action(1, g, length=60) * scale + loc
    assert torch.equal(back.feature_loc, m.feature_loc) and torch.equal(back.feature_scale, m.feature_scale)
    assert float(((m.feature_loc - loc.double()).abs() / scale).max()) < 1  # it learned the raw units
    assert torch.equal(back.filter(raw), m.filter(raw))
    assert torch.equal(back.log_likelihood(raw), m.log_likelihood(raw))
    assert back.high_state_names == m.high_state_names
    unscaled = GHDBN(3, scaling="none")
    unscaled.load_state_dict({k: v for k, v in m.state_dict().items() if not k.startswith("feature_")}, strict=False)
    assert not torch.allclose(unscaled.filter(raw), m.filter(raw))  # the scaling is what makes them equal


def test_a_named_demo_changes_nothing_learning_does_and_labels_its_xh():
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    kinds = [0, 1, 2, 0, 1]
    demos = [synthetic_action(k, g1, length=40) for k in kinds]
    assert all(torch.equal(d, synthetic_action(k, g2, length=40)) for d, k in zip(demos, kinds))
    plain, named = GHDBN(3), GHDBN(3)
    went = []
    for d, k in zip(demos, kinds):
        a, b = plain.learn(d), named.learn(d, name=("approach", "dislocate", "hit")[k])
        assert repr(a) == repr(b)  # the same report (repr: NaN scores compare equal)
        went.append(a.high_state)  # where the unnamed learning put it (no merging: indices stay)
    sa = {k: v for k, v in plain.state_dict().items() if k != "_extra_state"}
    sb = {k: v for k, v in named.state_dict().items() if k != "_extra_state"}
    assert same_state_dict(sa, sb)
    want = [None] * plain.num_high_states
    for h, k in zip(went, kinds):  # each XH named after the first demonstration that went to it
        want[h] = want[h] or ("approach", "dislocate", "hit")[k]
    assert plain.num_high_states >= 2
    assert named.high_state_names == want and plain.high_state_names == [None] * plain.num_high_states


def test_a_named_demo_into_an_xh_named_otherwise_warns_and_keeps_the_name():
    g = torch.Generator().manual_seed(0)
    m = GHDBN(3)
    first = m.learn(synthetic_action(0, g, length=40), name="approach")
    with pytest.warns(UserWarning, match="already named 'approach'") as caught:
        again = m.learn(synthetic_action(0, g, length=40), high_state=first.high_state, name="reach")
    assert caught[0].filename == __file__  # the warning points at the caller's line
    assert again.high_state == first.high_state and m.high_state_names[first.high_state] == "approach"


@pytest.mark.parametrize("name,err", [(3, TypeError), ("", ValueError), (["a"], TypeError)])
def test_a_bad_name_at_learn_time_is_refused_before_learning(name, err):
    g = torch.Generator().manual_seed(0)
    m = GHDBN(3)
    m.learn(synthetic_action(0, g, length=40), name="approach")
    before, state = names_state(m)
    with pytest.raises(err):
        m.learn(synthetic_action(1, g, length=40), name=name)
    assert m.high_state_names == before and same_state_dict(m.state_dict(), state)


def test_names_follow_merges_by_hand_and_in_learning():
    g = torch.Generator().manual_seed(0)
    m = GHDBN(3)
    for k in range(3):
        m.learn(synthetic_action(k, g, length=40), high_state=m.num_high_states)
    m.learn(synthetic_action(0, g, length=40), high_state=m.num_high_states)  # 4 XH
    for h, n in ((0, "a"), (2, "c"), (3, "d")):
        m.name_high_state(h, n)
    m.merge_high(1, 0)  # 1 is unnamed: the merged state takes 0's name; the later ones move down
    assert m.high_state_names == ["a", "c", "d"]
    with pytest.warns(UserWarning, match="keeps the name 'c'"):
        m.merge_high(1, 2)  # both named: the kept state's name stays
    assert m.high_state_names == ["a", "c"]
    # merges inside learn (settings that merge on seed 4's ninth demonstration, found by search)
    g = torch.Generator().manual_seed(4)
    m = GHDBN(3, growth="adapt", merge_threshold=2.0, growth_threshold=0.05, merge_max_gain=5.0)
    merged = 0
    for i in range(12):
        before, H = m.high_state_names, m.num_high_states
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = m.learn(synthetic_action(i % 3, g, length=40), name="abc"[i % 3])
        names = before + [None] * (r.num_high_states + len(r.merged) - H)  # a state appended before merging
        alive = list(range(len(names)))
        for keep, drop in r.merged:  # documented: indices as before the merge
            k, d = alive.index(keep), alive.index(drop)
            names[k] = names[k] or names[d]
            del names[d]
            alive.remove(drop)
        names[r.high_state] = names[r.high_state] or "abc"[i % 3]
        assert m.high_state_names == names
        merged += len(r.merged)
    assert merged >= 1


def test_a_refused_learn_many_restores_the_names():
    g = torch.Generator().manual_seed(0)
    m = GHDBN(3)
    m.learn(synthetic_action(0, g, length=40), name="approach")
    before, state = names_state(m)
    bad = synthetic_action(1, g, length=40)
    bad[5, 0] = float("nan")
    with pytest.raises(ValueError):
        m.learn_many([synthetic_action(2, g, length=40), bad])
    assert m.high_state_names == before and same_state_dict(m.state_dict(), state)
