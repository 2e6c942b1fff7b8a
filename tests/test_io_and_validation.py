"""Saving and loading never unpickle and refuse damaged files; bad input is refused, model unchanged."""
from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from ghdbn_torch import GHDBN


def snapshot(model: GHDBN) -> dict:
    return {k: v.clone() for k, v in model.state_dict().items()}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(a[k].shape == b[k].shape and torch.equal(a[k], b[k]) for k in a)


@pytest.fixture()
def model(learned3):
    m = GHDBN(3, dtype=torch.float64)
    m.load_state_dict(learned3[0].state_dict())
    return m


def test_round_trip_is_exact(model, tmp_path):
    path = tmp_path / "m.ghdbn"
    model.save(path)
    back = GHDBN.load(path)
    assert same(snapshot(back), snapshot(model))
    assert back.config == model.config
    x = torch.randn(40, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert torch.equal(back.filter(x), model.filter(x))
    # learning goes on identically after a round trip
    d = torch.randn(50, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)).cumsum(0) / 5
    r1, r2 = model.learn(d), back.learn(d)
    assert r1.high_state == r2.high_state and same(snapshot(back), snapshot(model))
    assert [p.name for p in tmp_path.iterdir()] == ["m.ghdbn"], "no temporary file left behind"


def test_save_is_atomic(model, tmp_path, monkeypatch):
    path = tmp_path / "m.ghdbn"
    model.save(path)
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr("ghdbn_torch.models.io.save_file", broken)
    with pytest.raises(OSError, match="disk full"):
        model.save(path)
    assert path.read_bytes() == before, "a failed save leaves the old file as it was"
    assert [p.name for p in tmp_path.iterdir()] == ["m.ghdbn"]


def test_truncated_tampered_and_foreign_files(model, tmp_path):
    path = tmp_path / "m.ghdbn"
    model.save(path)
    data = path.read_bytes()
    (tmp_path / "trunc").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable ghdbn-torch model"):
        GHDBN.load(tmp_path / "trunc")
    tampered = bytearray(data)
    tampered[-5] ^= 0xFF  # flip bits inside the last tensor's bytes
    (tmp_path / "tamp").write_bytes(bytes(tampered))
    with pytest.raises(ValueError, match="integrity check"):
        GHDBN.load(tmp_path / "tamp")
    save_file({"w": torch.zeros(3)}, str(tmp_path / "foreign"), metadata={"format": "other"})
    with pytest.raises(ValueError, match="not a ghdbn-torch model"):
        GHDBN.load(tmp_path / "foreign")
    (tmp_path / "text").write_text(json.dumps({"hello": 1}))
    with pytest.raises(ValueError):
        GHDBN.load(tmp_path / "text")
    (tmp_path / "empty").write_bytes(b"")
    with pytest.raises(ValueError):
        GHDBN.load(tmp_path / "empty")
    with pytest.raises(FileNotFoundError):
        GHDBN.load(tmp_path / "missing")


class _Payload:
    def __reduce__(self):
        return (os.system, (f"touch {_Payload.marker}",))


def test_a_pickle_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    _Payload.marker = str(marker)
    path = tmp_path / "evil.ghdbn"
    path.write_bytes(pickle.dumps({"model": _Payload()}))
    with pytest.raises(ValueError):
        GHDBN.load(path)
    torch.save({"x": _Payload()}, tmp_path / "evil.pt")
    with pytest.raises(ValueError):
        GHDBN.load(tmp_path / "evil.pt")
    assert not marker.exists(), "loading must never execute code from the file"


BAD_OBS = [
    (torch.full((10, 3), float("nan")), ValueError, "NaN"),
    (torch.full((10, 3), float("inf")), ValueError, "infinite"),
    (torch.zeros(10, 4), ValueError, "D=3"),
    (torch.zeros(0, 3), ValueError, "empty"),
    (torch.zeros(10, 3, dtype=torch.long), TypeError, "floating"),
    (torch.zeros(10, 3, dtype=torch.bool), TypeError, "floating"),
    (torch.zeros(3), ValueError, "shape"),
    (torch.zeros(2, 2, 10, 3), ValueError, "shape"),
    ([[0.0, 1.0, 2.0]], TypeError, "Tensor"),
]


@pytest.mark.parametrize("obs,err,msg", BAD_OBS)
def test_bad_observations_are_refused(model, obs, err, msg):
    before = snapshot(model)
    for call in (model.filter, model.log_likelihood):
        with pytest.raises(err, match=msg):
            call(obs)
    if not (isinstance(obs, torch.Tensor) and obs.ndim == 4):
        with pytest.raises((ValueError, TypeError)):
            model.learn(obs)
    assert same(snapshot(model), before), "a refused call leaves the model exactly as it was"


@pytest.mark.parametrize("lengths,err", [
    (torch.tensor([5.0, 3.0]), TypeError),
    (torch.tensor([5, 3, 2]), ValueError),
    (torch.tensor([0, 3]), ValueError),
    (torch.tensor([11, 3]), ValueError),
    ("5,3", TypeError),
])
def test_bad_lengths_are_refused(model, lengths, err):
    x = torch.zeros(2, 10, 3, dtype=torch.float64)
    with pytest.raises(err, match="lengths"):
        model.filter(x, lengths=lengths)
    with pytest.raises(ValueError, match="lengths"):
        model.filter(x[0], lengths=torch.tensor([5]))


def test_numpy_input_and_other_devices_and_dtypes(model):
    x = np.random.default_rng(0).normal(size=(20, 3))
    p = model.filter(x)
    assert p.dtype == torch.float64 and torch.allclose(p, model.filter(torch.from_numpy(x)))
    assert model.filter(torch.from_numpy(x).float()).dtype == torch.float64


def test_untrained_model_and_bad_settings():
    m = GHDBN(3)
    with pytest.raises(RuntimeError, match="learned nothing"):
        m.filter(torch.zeros(5, 3))
    with pytest.raises(ValueError, match="two distinct frames"):
        GHDBN(3).learn(torch.zeros(1, 3))
    for kwargs in ({"obs_dim": 0}, {"obs_dim": 3, "eta": 0.0}, {"obs_dim": 3, "growth": "magic"},
                   {"obs_dim": 3, "eta_schedule": "sometimes"}, {"obs_dim": 3, "covariance": "diag-ish"}):
        with pytest.raises(ValueError):
            GHDBN(**kwargs)


def test_streaming_frame_checks(model):
    f = model.stream()
    with pytest.raises(ValueError, match="shape"):
        f.step(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="NaN"):
        f.step(torch.tensor([0.0, float("nan"), 0.0]))
    assert f.t == 0
    fb = model.stream(batch_size=4)
    assert fb.step(torch.zeros(4, 3)).shape == (4, model.num_high_states)
