"""Action names of a GHDBN's XH states: set by hand or at learn time, following appends and merges, saved with it.

Notation: H = XH states. The model learns its XH states without labels; a name is only a label a user
puts on one (``model.name_high_state(h, "approach")``, or ``model.learn(demo, name="approach")``, which
names the XH the demonstration went to after the unsupervised learning chose it). Names never change
what learning or inference does.

The names are a list of H entries, a non-empty ``str`` or None (unnamed), kept on the model
(``model._high_names``) and maintained by the structure changes: a new XH is unnamed
(:func:`appended`); when XH ``drop`` merges into ``keep`` the merged state keeps ``keep``'s name, or
``drop``'s if ``keep`` had none, and the later states move down one index with their names
(:func:`merged`). Two XH may carry the same name (one action learned as two XH).

They travel in the model's state dict as its extra state (:func:`encode`: a uint8 tensor of the
UTF-8 JSON list, under the key ``_extra_state``), so whatever restores a state dict (a refused
``learn`` rolling back, ``load_state_dict``, a copy) restores them too; a state dict without that
key (one written before the names) leaves every XH unnamed. Model files hold them in the JSON
header instead (:mod:`.io`, version 4).
"""
from __future__ import annotations

import json
import os
import sys
import warnings

import torch
from torch import Tensor

from .validation import as_index

__all__ = ["EXTRA_STATE_KEY", "aligned", "appended", "check_name", "decode", "encode", "fill_missing", "label",
           "merged", "parse", "set_name"]

EXTRA_STATE_KEY = "_extra_state"  # torch's key for nn.Module.get_extra_state
MAX_NAME_LENGTH = 200


def check_name(name, what: str = "name") -> str | None:
    """``name`` as a valid XH name (a non-empty str of at most MAX_NAME_LENGTH characters, UTF-8 encodable),
    or None; anything else is a TypeError or ValueError saying what was expected."""
    if name is None:
        return None
    if not isinstance(name, str):
        raise TypeError(f"{what} must be a str (an action name such as 'approach') or None, "
                        f"got {type(name).__name__} {name!r}")
    if not name.strip():
        raise ValueError(f"{what} must be a non-empty action name, got {name!r}")
    if len(name) > MAX_NAME_LENGTH:
        raise ValueError(f"{what} must be at most {MAX_NAME_LENGTH} characters, got {len(name)}")
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        raise ValueError(f"{what} must be valid text (it holds an unpaired surrogate): {name!r}") from None
    return name


def aligned(model) -> list[str | None]:
    """The model's names as a list of exactly H entries. A model whose XH count changed outside
    :mod:`.structure` (CPT buffers assigned by hand) keeps the names of its first states and leaves
    the others unnamed."""
    names = list(getattr(model, "_high_names", []))
    H = model.num_high_states
    if len(names) != H:
        names = (names + [None] * H)[:H]
        model._high_names = names
    return names


def set_name(model, h, name) -> None:
    """Name XH ``h`` (an int in [0, H)) ``name`` (str, or None to clear); checked before anything changes."""
    H = model.num_high_states
    h = as_index(h, "h")
    name = check_name(name)
    if not 0 <= h < H:
        raise ValueError(f"h must be an XH state in [0, {H}) (the model has {H}), got {h}")
    names = aligned(model)
    names[h] = name
    model._high_names = names


def label(model, h: int, name: str | None) -> None:
    """After learning: the demonstration given ``name`` went to XH ``h``. An unnamed XH takes the name; one
    named otherwise keeps its name and a UserWarning says so (the unsupervised learning put two named
    actions in one XH)."""
    if name is None:
        return
    names = aligned(model)
    if names[h] is None:
        names[h] = name
    elif names[h] != name:
        warnings.warn(f"the demonstration named {name!r} went to XH {h}, already named {names[h]!r}: the name "
                      f"{names[h]!r} is kept (rename it with name_high_state)", UserWarning, stacklevel=_user_level())
    model._high_names = names


def _user_level() -> int:
    """The ``stacklevel`` of the first caller outside this package (a warning points at the user's line)."""
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    level, frame = 1, sys._getframe(1)
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(package + os.sep):
        frame, level = frame.f_back, level + 1
    return level


def appended(model) -> None:
    """A new XH was appended (:func:`.structure.append_high`): it is unnamed. Call after the append."""
    names = list(getattr(model, "_high_names", []))
    model._high_names = (names + [None] * model.num_high_states)[:model.num_high_states - 1] + [None]


def merged(model, keep: int, drop: int) -> None:
    """XH ``drop`` merged into ``keep`` (:func:`.structure.merge_high`), indices as before the merge. Call
    before the merge deletes ``drop``'s rows (while H still counts it). Two different names: ``keep``'s
    stays, with a UserWarning."""
    names = aligned(model)
    a, b = names[keep], names[drop]
    if a is None:
        names[keep] = b
    elif b is not None and a != b:
        warnings.warn(f"XH {drop} ({b!r}) merged into XH {keep} ({a!r}); the merged state keeps the name {a!r}",
                      UserWarning, stacklevel=_user_level())
    del names[drop]
    model._high_names = names


# ---------------------------------------------------------------------- state dict and file header
def encode(names: list[str | None]) -> Tensor:
    """The names as a uint8 tensor of their UTF-8 JSON list (the model's extra state)."""
    data = json.dumps(list(names), ensure_ascii=False).encode("utf-8")
    return torch.frombuffer(bytearray(data), dtype=torch.uint8).clone()


def parse(value, H: int, where: str = "the names") -> list[str | None]:
    """A JSON list (text) of H names, each a valid name or null, as a list; ValueError otherwise."""
    try:
        names = json.loads(value)
    except (ValueError, RecursionError) as e:
        raise ValueError(f"{where} are not JSON ({e})") from None
    if not isinstance(names, list) or len(names) != H:
        raise ValueError(f"{where} must be a JSON list of {H} names (one per XH state, null for unnamed), got "
                         f"{json.dumps(names)[:80]}")
    for i, n in enumerate(names):
        try:
            check_name(n, f"the name of XH {i}")
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: {e}") from None
    return names


def decode(t, H: int) -> list[str | None]:
    """The names held in the extra state ``t`` (a uint8 tensor from :func:`encode`) of a model of H XH."""
    if not isinstance(t, Tensor) or t.dtype != torch.uint8 or t.ndim != 1:
        raise ValueError(f"the XH names (state dict key {EXTRA_STATE_KEY!r}) must be a 1-D uint8 tensor of UTF-8 "
                         f"JSON, got {type(t).__name__}")
    try:
        text = bytes(t.cpu().numpy().tobytes()).decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"the XH names (state dict key {EXTRA_STATE_KEY!r}) are not UTF-8") from None
    return parse(text, H, "the XH names")


def fill_missing(state_dict: dict, prefix: str) -> None:
    """Before ``load_state_dict``: a state dict without names (written before them) leaves every XH unnamed."""
    key = prefix + EXTRA_STATE_KEY
    init = state_dict.get(prefix + "high_init")
    if key not in state_dict and init is not None:
        state_dict[key] = encode([None] * int(init.shape[0]))
