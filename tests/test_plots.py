"""Plot functions: Figures built without pyplot state or a backend switch, drawing into a given axes,
one palette across figures, PNGs at 150 dpi; notebooks that carry their figures when executed."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pytest
import torch
from matplotlib.colors import to_hex, to_rgb
from matplotlib.figure import Figure

from ghdbn_torch.experiments import figures as fg
from ghdbn_torch.imitation.experiment import plot_strip
from ghdbn_torch.imitation.loop import ActionRecord, Pairing, Run
from ghdbn_torch.palette import (ACTION_COLOURS, EXTRA_COLOURS, SCENE_COLOURS, UNMAPPED, action_colour,
                                 action_colours, scene_colour)

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("approach", "dislocate", "hit")


@pytest.fixture(scope="module")
def inputs(learned3):
    """What every plot function needs, from a model learned on three synthetic actions."""
    model, demos, reports, (mu, sd) = learned3
    mapping = [None] * model.num_high_states
    for (kind, _), r in zip(demos, reports):
        mapping[r.high_state] = mapping[r.high_state] or NAMES[kind]
    post = model.filter(torch.cat([demos[0][1], demos[1][1]])).numpy()  # two actions in a row
    T0 = len(demos[0][1])
    raw = [((d * sd + mu), NAMES[k]) for k, d in demos]  # the demonstrations in their own units
    t = np.linspace(0, 1, 11)
    curves = {n: {"fpr": t.tolist(), "tpr": (t ** (0.3 + 0.3 * i)).tolist()} for i, n in enumerate(NAMES)}
    aucs = {n: 0.9 - 0.1 * i for i, n in enumerate(NAMES)}
    base = {"roc": curves, "auc": aucs}
    T, H = 40, 3
    probs = np.zeros((T, H))
    probs[:20, 0], probs[20:, 1], probs[20:, 2] = 1.0, 0.7, 0.3  # XH 1 and 2 are both dislocate
    frames = [{"hand": [20.0 + 5 * i, 30.0], "obj": [100.0, 60.0], "target": [200.0, 100.0]} for i in range(T)]
    run = Run(hand=np.zeros((T, 2)), obj=np.zeros((T, 2)), target=np.zeros(2), held=np.zeros(T, bool),
              features=np.zeros((T, 3)), high_probs=probs, frames=frames,
              actions=[ActionRecord(Pairing(0, "object", "approach", np.zeros((H, 2))), 0, 20, True),
                       ActionRecord(Pairing(1, "target", "dislocate", np.zeros((H, 2))), 20, T, True)])
    return {"model": model, "mapping": mapping, "post": post, "segments": [(NAMES[demos[0][0]], 0, T0),
                                                                           (NAMES[demos[1][0]], T0, len(post))],
            "raw": raw, "mu": mu, "sd": sd, "curves": curves, "aucs": aucs, "base": base, "run": run,
            "strip_names": ["approach", "dislocate", "dislocate"], "strip_probs": probs}


BUILDERS = {
    "posterior": lambda i, ax=None: fg.plot_posterior(i["post"], i["mapping"], segments=i["segments"], ax=ax),
    "itm": lambda i, ax=None: fg.plot_itm(i["model"], i["raw"], mean=i["mu"], std=i["sd"], ax=ax),
    "itm_model_only": lambda i, ax=None: fg.plot_itm(i["model"], ax=ax),
    "confusion": lambda i, ax=None: fg.plot_confusion(np.full((3, 3), 1 / 3), list(NAMES), np.eye(3), ax=ax),
    "roc": lambda i, ax=None: fg.plot_roc(i["curves"], i["aucs"], i["base"], ax=ax),
    "strip": lambda i, ax=None: plot_strip(i["run"], i["strip_names"], title="a run", ax=ax),
}


def _line_colours(fig) -> dict[str, str]:
    """Label -> hex colour of every labelled line of a figure."""
    return {ln.get_label(): to_hex(ln.get_color()) for ax in fig.axes for ln in ax.lines
            if not ln.get_label().startswith("_")}


@pytest.mark.parametrize("name", list(BUILDERS))
def test_returns_a_figure_and_leaves_pyplot_alone(inputs, name):
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    fig = BUILDERS[name](inputs)
    assert type(fig) is Figure and fig.axes
    assert plt.get_fignums() == before  # nothing registered with pyplot, nothing to close


@pytest.mark.parametrize("pyplot_axes", [False, True])
@pytest.mark.parametrize("name", list(BUILDERS))
def test_draws_into_a_given_axes(inputs, name, pyplot_axes):
    import matplotlib.pyplot as plt

    if pyplot_axes:  # the usual notebook idiom: axes of the caller's own pyplot figure
        own, ax = plt.subplots()
    else:
        own = Figure()
        ax = own.add_subplot()
    try:
        assert not (ax.lines or ax.collections or ax.images or ax.patches)
        out = BUILDERS[name](inputs, ax=ax)
        assert out is ax.figure is own
        assert own.axes == [ax]  # no panel of its own added
        assert ax.lines or ax.collections or ax.images
    finally:
        if pyplot_axes:
            plt.close(own)


def test_plotted_values_are_the_inputs(inputs):
    """The curves are the posterior summed over the XH of each action; the ITM's nodes are the
    model's means mapped back to the demonstrations' units, one segment per ITM edge."""
    i = inputs
    lines = {ln.get_label(): ln.get_ydata() for ln in fg.plot_posterior(i["post"], i["mapping"]).axes[0].lines}
    for n in dict.fromkeys(i["mapping"]):
        cols = [h for h, m in enumerate(i["mapping"]) if m == n]
        np.testing.assert_allclose(lines[f"P({n or 'unmapped'})"], i["post"][:, cols].sum(1))
    strip = _strip_lines(plot_strip(i["run"], i["strip_names"]))
    np.testing.assert_allclose(strip["P(approach)"], i["strip_probs"][:, 0])
    np.testing.assert_allclose(strip["P(dislocate)"], i["strip_probs"][:, 1:].sum(1))
    ax = fg.plot_itm(i["model"], i["raw"], mean=i["mu"], std=i["sd"]).axes[0]
    want = (i["model"].means.double() * i["sd"] + i["mu"]).numpy()
    nodes = next(c for c in ax.collections if c.get_zorder() == 3).get_offsets()  # the nodes, drawn on top
    np.testing.assert_allclose(nodes, want[:, [0, 1]], rtol=1e-5, atol=1e-5)
    assert len(ax.lines) == int(torch.triu(i["model"].itm.adjacency, 1).sum())


def _strip_lines(fig) -> dict[str, np.ndarray]:
    return {ln.get_label(): ln.get_ydata() for ax in fig.axes for ln in ax.lines if ln.get_label().startswith("P(")}


def test_backend_is_never_touched(inputs, monkeypatch, tmp_path):
    def refuse(*a, **k):
        raise AssertionError("matplotlib.use called")

    monkeypatch.setattr(matplotlib, "use", refuse)
    backend = matplotlib.rcParams._get("backend")  # read without resolving it
    resolved = matplotlib.get_backend()
    for build in BUILDERS.values():
        fg.save_figure(build(inputs), tmp_path / "f.png")
    assert matplotlib.rcParams._get("backend") == backend
    assert matplotlib.get_backend() == resolved


def test_a_fresh_process_plots_without_pyplot_or_a_backend(tmp_path):
    """Plotting and saving import no pyplot and leave the backend unresolved (matplotlib's 'auto')."""
    script = f"""
import sys, numpy as np, matplotlib
from matplotlib import rcsetup
from ghdbn_torch.experiments import figures as fg
curves = {{"approach": {{"fpr": [0, 1], "tpr": [0, 1]}}}}
fig = fg.plot_roc(curves, {{"approach": 0.5}})
fg.save_figure(fig, {str(tmp_path / "roc.png")!r})
fg.save_figure(fg.plot_posterior(np.full((5, 2), 0.5), ["hit", None]), {str(tmp_path / "p.png")!r})
assert "matplotlib.pyplot" not in sys.modules, "pyplot imported"
assert matplotlib.rcParams._get("backend") is rcsetup._auto_backend_sentinel, "backend chosen"
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_no_backend_switch_in_package_or_notebooks():
    hits = [str(p.relative_to(ROOT)) for p in [*(ROOT / "ghdbn_torch").rglob("*.py"), *(ROOT / "notebooks").glob(
        "*.ipynb")] if "matplotlib.use" in p.read_text()]
    assert hits == []


def test_same_action_same_colour_in_every_figure(inputs):
    i = inputs
    post = _line_colours(fg.plot_posterior(i["post"], list(NAMES)[: i["post"].shape[1]] + [None] * (
        i["post"].shape[1] - 3)))
    roc = _line_colours(fg.plot_roc(i["curves"], i["aucs"]))
    strip = _line_colours(plot_strip(i["run"], i["strip_names"]))
    itm_ax = fg.plot_itm(i["model"], i["raw"]).axes[0]
    itm = {h.get_label(): to_hex(h.get_facecolor()[0]) for h in itm_ax.get_legend().legend_handles}
    for n in NAMES:
        assert post[f"P({n})"] == roc[f"{n} (AUC {i['aucs'][n]:.3f})"] == itm[n] == ACTION_COLOURS[n]
    for n in ("approach", "dislocate"):
        assert strip[f"P({n})"] == post[f"P({n})"]
    assert len({ACTION_COLOURS[n] for n in NAMES}) == 3


def test_own_action_names_agree_across_figures_given_the_data_sets_names():
    actions = ["reach", "push", "rest"]  # none of the tabletop's
    post = np.full((6, 3), 1 / 3)
    a = _line_colours(fg.plot_posterior(post, ["reach", "push", "rest"], actions=actions))
    curves = {n: {"fpr": [0, 1], "tpr": [0, 1]} for n in ("push", "reach")}  # 'rest' not scored
    b = _line_colours(fg.plot_roc(curves, {"push": 0.5, "reach": 0.5}, actions=actions))
    assert a["P(reach)"] == b["reach (AUC 0.500)"] and a["P(push)"] == b["push (AUC 0.500)"]
    assert len({a["P(reach)"], a["P(push)"], a["P(rest)"]}) == 3


def test_palette_rules():
    got = action_colours(["zeta", "hit", None, "alpha", "zeta"])
    assert got == {"zeta": EXTRA_COLOURS[1], "hit": ACTION_COLOURS["hit"], None: UNMAPPED, "alpha": EXTRA_COLOURS[0]}
    many = [f"a{k:02d}" for k in range(len(EXTRA_COLOURS) + 2)]
    assert action_colour("a07", many) == EXTRA_COLOURS[7 % len(EXTRA_COLOURS)]
    assert action_colour("approach") == ACTION_COLOURS["approach"]
    with pytest.raises(TypeError, match="str or None"):
        action_colours(["approach", 3])
    with pytest.raises(ValueError, match="scene element"):
        scene_colour("lamp")


def test_scene_colours_are_the_generated_videos():
    """Hand, object, target and table as the video renderer draws them (BGR bytes there)."""
    from ghdbn_torch.scenes.render import RenderOptions

    opts = RenderOptions()
    for element in ("hand", "object", "target", "table"):
        bgr = getattr(opts, element)
        np.testing.assert_allclose(scene_colour(element), np.array(bgr[::-1]) / 255)
    assert set(SCENE_COLOURS) >= {"hand", "object", "target", "robot"}


def test_strip_snapshots_use_the_scene_colours(inputs):
    fig = plot_strip(inputs["run"], inputs["strip_names"])
    snap = fig.axes[0]
    got = {to_hex(p.get_facecolor()[:3]) for p in snap.patches}
    assert got == {to_hex(scene_colour(e)) for e in ("hand", "object", "target")}
    assert to_rgb(snap.get_facecolor()) == pytest.approx(scene_colour("table"))


def test_nao_scene_uses_the_palette():
    pytest.importorskip("pybullet")
    from ghdbn_torch.robot import NaoScene

    scene = NaoScene(camera="top", auto_grasp=False, auto_release=False)
    try:
        p, cid = scene._pb, scene.client

        def rgb(body):
            return {tuple(np.round(v[7][:3], 4)) for v in p.getVisualShapeData(body, physicsClientId=cid)}

        assert rgb(scene.cube) == {tuple(np.round(scene_colour("object"), 4))}
        assert rgb(scene.marker) == {tuple(np.round(scene_colour("target"), 4))}
        assert rgb(scene.robot) == {tuple(np.round(scene_colour("robot"), 4))}
    finally:
        scene.close()


@pytest.mark.parametrize("name", list(BUILDERS))
def test_saved_png_is_150_dpi(inputs, name, tmp_path):
    from PIL import Image

    fig = BUILDERS[name](inputs)
    path = fg.save_figure(fig, tmp_path / "sub" / "f.png")
    with Image.open(path) as im:
        assert im.format == "PNG"
        assert im.size == tuple(np.round(fig.get_size_inches() * 150).astype(int))
        assert im.info["dpi"] == pytest.approx((150, 150), abs=0.1)


def test_imitation_experiment_saves_its_strip_at_150_dpi(tmp_path):
    from PIL import Image

    from ghdbn_torch.imitation.demos import learn_skill
    from ghdbn_torch.imitation.experiment import run_experiment

    skill = learn_skill(num_episodes=4, seed=0, merge_threshold=None, progress=False)
    res = run_experiment(robot="2d", trials=1, seed=1, out=tmp_path, skill=skill, progress=False)
    with Image.open(res["strip"]) as im:
        assert im.size == (12 * 150, round(4.4 * 150))  # figsize (2 in x 6 frames, 4.4 in) x 150 dpi


@pytest.mark.parametrize("notebook", ["01_recognition.ipynb", "02_imitation.ipynb", "03_pyro.ipynb"])
def test_notebooks_show_their_figures_inline(notebook):
    """Executed, every cell that plots (a package ``plot_`` function or pyplot's ``subplots(``) carries a PNG
    (not the text '<Figure size ...>')."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(ROOT / "notebooks" / notebook, as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    plotting = [c for c in nb.cells if c.cell_type == "code" and (("plot_" in c.source or "subplots(" in c.source)
                                                                   and "import" not in c.source)]
    assert plotting
    for cell in plotting:
        data = [o.get("data", {}) for o in cell.outputs]
        assert sum("image/png" in d for d in data) >= cell.source.count("plot_") + cell.source.count("subplots("), \
            cell.source
        assert not any(d.get("text/plain", "").startswith("<Figure") and "image/png" not in d for d in data)
