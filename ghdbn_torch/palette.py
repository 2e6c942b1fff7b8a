"""The colours of every figure: one per action, one per scene element.

Every plot in the package (recognition's posterior, ITM, ROC; the imitation strip; the 2-D and NAO
scenes) takes its colours from here, so an action or an element has the same colour wherever it is
drawn.

* Actions: the tabletop's four have fixed colours (:data:`ACTION_COLOURS`). Any other name (a data
  set of one's own) gets one of :data:`EXTRA_COLOURS` by its rank among the other unknown names of
  the figure's action list, sorted, so passing the data set's full action list to every figure
  gives every figure the same colours. ``None`` (an XH mapped to no action) is black.
* Scene elements (:data:`SCENE_COLOURS`): hand, object and target are the colours of the generated
  videos (:class:`~ghdbn_torch.scenes.render.RenderOptions`, the paper's Fig. 6: red hand, blue
  object, green target), so a drawn scene matches the frames beside it; ``robot`` is the simulated
  NAO's body, ``table`` the table top.

Colours are hex strings (actions) or RGB triples in [0, 1] (scene elements); both are accepted by
matplotlib, and the triples by PyBullet once an alpha is appended. The module imports nothing.
"""
from __future__ import annotations

from collections.abc import Iterable

__all__ = ["ACTION_COLOURS", "EXTRA_COLOURS", "SCENE_COLOURS", "UNMAPPED", "action_colour", "action_colours",
           "scene_colour"]

ACTION_COLOURS: dict[str, str] = {
    "approach": "#1f77b4",   # tab:blue
    "dislocate": "#ff7f0e",  # tab:orange
    "hit": "#d62728",        # tab:red
    "idle": "#7f7f7f",       # tab:gray
}
"""The tabletop actions' colours (matplotlib's tab10 blue, orange, red, grey)."""

EXTRA_COLOURS: tuple[str, ...] = ("#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf")
"""The rest of tab10 (green, purple, brown, pink, olive, cyan), cycled over other action names."""

UNMAPPED = "#000000"
"""The colour of ``None``: an XH that no action was named after."""

SCENE_COLOURS: dict[str, tuple[float, float, float]] = {
    "hand": (205 / 255, 40 / 255, 40 / 255),
    "object": (30 / 255, 95 / 255, 200 / 255),
    "target": (55 / 255, 165 / 255, 60 / 255),
    "table": (226 / 255, 222 / 255, 214 / 255),
    "robot": (0.78, 0.78, 0.8),
}
"""Scene elements as RGB in [0, 1]; hand, object, target and table are the generated videos' colours."""


def action_colours(names: Iterable[str | None]) -> dict[str | None, str]:
    """The colour of each of ``names``: fixed ones for the tabletop actions and ``None``; the other
    names, sorted, take :data:`EXTRA_COLOURS` in turn (cycling past six).

    Args:
        names: action names (repeats and ``None`` allowed).

    Returns:
        ``{name: hex colour}`` for every distinct name given.

    Raises:
        TypeError: a name that is neither a string nor None.
    """
    names = list(dict.fromkeys(names))
    for n in names:
        if n is not None and not isinstance(n, str):
            raise TypeError(f"action names must be str or None, got {type(n).__name__} {n!r}")
    other = sorted(n for n in names if n is not None and n not in ACTION_COLOURS)
    rank = {n: i for i, n in enumerate(other)}
    return {n: UNMAPPED if n is None else ACTION_COLOURS.get(n) or EXTRA_COLOURS[rank[n] % len(EXTRA_COLOURS)]
            for n in names}


def action_colour(name: str | None, actions: Iterable[str | None] = ()) -> str:
    """One action's colour, as :func:`action_colours` gives it among ``actions`` (plus ``name``).

    Args:
        name: the action (or None for an unmapped XH).
        actions: the figure's (ideally the data set's) action names; only needed for names other
            than the tabletop's.
    """
    return action_colours([*actions, name])[name]


def scene_colour(element: str) -> tuple[float, float, float]:
    """A scene element's RGB colour in [0, 1].

    Raises:
        ValueError: an element other than those of :data:`SCENE_COLOURS`.
    """
    if element not in SCENE_COLOURS:
        raise ValueError(f"scene element must be one of {sorted(SCENE_COLOURS)}, got {element!r}")
    return SCENE_COLOURS[element]
