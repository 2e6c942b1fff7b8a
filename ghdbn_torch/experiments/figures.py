"""Figures of the recognition experiment, as matplotlib :class:`~matplotlib.figure.Figure` objects.

* :func:`plot_posterior` — paper Fig. 5: P(XH_t | y_1:t) summed per mapped action over time, the
  true action drawn as a band, with a few frames of the video above it if one is given;
* :func:`plot_itm` — a model's ITM (XL nodes and edges) in feature space, two projections, nodes
  coloured by the action of the training frames nearest to them when those are given;
* :func:`plot_confusion` — the confusion matrix as a heat map, beside the paper's Table I if given;
* :func:`plot_roc` — one-vs-rest ROC curves per action;
* :func:`save_figure` — write a figure as PNG (150 dpi); the experiment runner, and so the CLI,
  saves with it.

Each ``plot_*`` builds its figure with the object-oriented API (no pyplot state: nothing is
registered, nothing needs closing) and returns it; given ``ax=``, it draws its main panel into that
axes and returns the axes' figure instead. No function here selects or switches matplotlib's
backend, so in Jupyter a returned figure shows inline (as a cell's value, or ``display(fig)``) and
a script's own ``plt.show()`` keeps working. Colours come from :mod:`ghdbn_torch.palette`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .._extras import require
from ..palette import action_colours

__all__ = ["DPI", "plot_confusion", "plot_itm", "plot_posterior", "plot_roc", "save_figure"]

DPI = 150
"""Resolution of saved figures (pixels per inch)."""

NO_FRAMES = "white"
"""The fill of an ITM node no training frame is nearest to (or of every node, drawn without demos)."""

RECOGNITION_FEATURES = ("hand speed (px/s)", "distance variation (px/s)", "hand-object angle (rad)")
"""Axis names of the tabletop's recognition features (three columns)."""


def _figure(figsize: tuple[float, float]):
    """A new figure outside pyplot (constrained layout)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


def save_figure(fig, path, dpi: int = DPI) -> Path:
    """Write ``fig`` as a PNG at ``dpi`` (150), making the folder; returns the path.

    The image is ``figsize × dpi`` pixels (no tight cropping), so its size is known in advance.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def _as_array(x) -> np.ndarray:
    """A tensor or array-like as a float64 numpy array (on the CPU)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().double().numpy()
    return np.asarray(x, dtype=np.float64)


def _frames(path, ts) -> list[np.ndarray]:
    """Frames ``ts`` of a video file, RGB."""
    cv2 = require("cv2", "reading video frames")

    cap = cv2.VideoCapture(str(path))
    out, t, want = [], 0, set(ts)
    while want:
        ok, img = cap.read()
        if not ok:
            break
        if t in want:
            out.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            want.discard(t)
        t += 1
    cap.release()
    return out


def plot_posterior(post, mapping=None, *, segments=None, video=None, actions=None, num_frames: int = 6,
                   ylabel: str = "P(XH | y_1:t)", title: str | None = "online P(XH) (band at the bottom: true action)",
                   ax=None):
    """Fig. 5: P(XH) summed per action over time, the true action as a band at the bottom.

    Args:
        post: ``(T, H)`` posterior over XH (array or tensor), e.g. ``model.filter(obs)``.
        mapping: XH -> action name (or None, unmapped), length H; None for one curve per XH.
        segments: ``(action, start, stop)`` truth ranges to draw as bands; ``video.segments`` if
            None and a video is given.
        video: a :class:`~ghdbn_torch.experiments.data.Video`: its frames go in a top row (only
            when no ``ax`` is given) and its segments are the default bands.
        actions: the action names the colours are assigned over (the data set's, so that every
            figure agrees, :func:`~ghdbn_torch.palette.action_colours`); by default those drawn.
        num_frames: video frames to show.
        ylabel, title: the posterior panel's labels.
        ax: draw the posterior panel into this axes instead of a new figure.

    Returns:
        The figure (``ax.figure`` if ``ax`` was given).
    """
    post = _as_array(post)
    if post.ndim != 2:
        raise ValueError(f"post must be (T, H), got shape {tuple(post.shape)}")
    T, H = post.shape
    mapping = [f"XH {h}" for h in range(H)] if mapping is None else list(mapping)
    if len(mapping) != H:
        raise ValueError(f"mapping names {len(mapping)} XH states but post has {H}")
    if segments is None and video is not None:
        segments = video.segments
    segments = list(segments or [])
    colours = action_colours([*(actions or ()), *mapping, *(a for a, _, _ in segments)])
    if ax is None:
        imgs = []
        if video is not None and num_frames > 0:
            ts = np.linspace(0, T - 1, num_frames).round().astype(int).tolist()
            imgs = list(zip(ts, _frames(video.path, ts)))
        fig = _figure((10, 4.6) if imgs else (10, 3.0))
        if imgs:
            gs = fig.add_gridspec(2, len(imgs), height_ratios=[1, 1.6])
            for i, (t, img) in enumerate(imgs):
                top = fig.add_subplot(gs[0, i])
                top.imshow(img)
                top.set_title(f"#{t}", fontsize=8)
                top.axis("off")
            ax = fig.add_subplot(gs[1, :])
        else:
            ax = fig.add_subplot()
    for name in dict.fromkeys(mapping):
        cols = [h for h, m in enumerate(mapping) if m == name]
        ax.plot(post[:, cols].sum(1), color=colours[name], lw=1.6, label=f"P({name or 'unmapped'})")
    for a, s, e in segments:
        ax.axvspan(s - 0.5, e - 0.5, ymin=0.0, ymax=0.06, color=colours[a], alpha=0.9)
        ax.text((s + e) / 2, 1.04, a, ha="center", fontsize=8, color=colours[a])
    ax.set_xlim(-0.5, T - 0.5)
    ax.set_ylim(0, 1.1)
    ax.set_xlabel("frame")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8, loc="center right")
    if title:
        ax.set_title(title, fontsize=9)
    return ax.figure


def _demo_frames(demos, D: int) -> tuple[np.ndarray, list[str]]:
    """Stack demonstrations (objects with ``features`` and ``action``, or ``(features, action)``
    pairs) into ``(N, D)`` frames and one action name per frame."""
    xs, lab = [], []
    for d in demos:
        x, a = (d.features, d.action) if hasattr(d, "features") else d
        x = _as_array(x)
        if x.ndim != 2 or x.shape[1] != D:
            raise ValueError(f"each demonstration must be (T, {D}) features, got shape {tuple(x.shape)}")
        xs.append(x)
        lab += [a] * len(x)
    return (np.concatenate(xs) if xs else np.zeros((0, D))), lab


def plot_itm(model, demos=None, *, mean=None, std=None, actions=None, feature_names=None, ax=None):
    """A model's ITM graph (XL nodes and edges) in feature space: the first feature against the
    second and the third (the tabletop's speed against distance variation and angle).

    Args:
        model: a :class:`~ghdbn_torch.models.ghdbn.GHDBN`; its nodes are drawn in the units of the
            observations it was given (``model.means``).
        demos: training demonstrations to draw as dots and to colour the nodes by (each node takes
            the action most frequent among the frames nearest to it, white if none): objects with ``features``
            ``(T, D)`` and ``action`` (e.g. :class:`~ghdbn_torch.experiments.data.Video`), or
            ``(features, action)`` pairs, in the features' own units. None: the graph alone.
        mean, std: if the model was given standardised features ``(x - mean) / std``, the
            standardisation, so that its nodes are drawn in the demonstrations' units.
        actions: the action names the colours are assigned over (:func:`plot_posterior`).
        feature_names: axis labels, one per feature; the tabletop's for three features, else
            ``feature j``.
        ax: draw the first projection into this axes instead of a new figure.

    Returns:
        The figure (``ax.figure`` if ``ax`` was given).
    """
    nodes = _as_array(model.means)
    adj = model.itm.adjacency.detach().cpu().numpy()
    L, D = nodes.shape
    if std is not None:
        nodes = nodes * _as_array(std)
    if mean is not None:
        nodes = nodes + _as_array(mean)
    x, lab = _demo_frames(demos or [], D)
    if feature_names is None:
        feature_names = RECOGNITION_FEATURES if D == 3 else tuple(f"feature {j}" for j in range(D))
    names = tuple(feature_names)
    if len(names) != D:
        raise ValueError(f"feature_names must name {D} features, got {len(names)}")
    if D == 1:  # one feature: against itself, so the nodes lie on the diagonal
        x, nodes, names = np.c_[x, x], np.c_[nodes, nodes], names * 2
    colours = action_colours([*(actions or ()), *sorted(set(lab))])
    if len(x) and L:
        nearest = np.argmin(((x[:, None] - nodes[None]) ** 2).sum(-1), 1)
        lab_arr = np.asarray(lab, dtype=object)
        owner = []
        for k in range(L):
            mine = list(lab_arr[nearest == k])
            owner.append(max(dict.fromkeys(mine), key=mine.count) if mine else None)
        node_colours = [colours[o] if o is not None else NO_FRAMES for o in owner]
    else:
        node_colours = [NO_FRAMES] * L
    pairs = (1, 2) if nodes.shape[1] >= 3 else (1,)
    if ax is None:
        fig = _figure((5 * len(pairs), 4))
        axes = [fig.add_subplot(1, len(pairs), i + 1) for i in range(len(pairs))]
        fig.suptitle(f"learned ITM: {L} XL nodes, {int(np.triu(adj).sum())} edges"
                     + (" (dots: training frames)" if len(x) else ""), fontsize=10)
    else:
        axes, pairs = [ax], pairs[:1]
    for a, j in zip(axes, pairs):
        if len(x):
            a.scatter(x[:, 0], x[:, j], s=4, c=[colours[n] for n in lab], alpha=0.15)
        for p, q in zip(*np.nonzero(np.triu(adj))):
            a.plot(nodes[[p, q], 0], nodes[[p, q], j], color="0.4", lw=0.7)
        a.scatter(nodes[:, 0], nodes[:, j], s=28, c=node_colours, edgecolors="k", zorder=3)
        a.set_xlabel(names[0])
        a.set_ylabel(names[j])
    for n in sorted(set(lab)):
        axes[0].scatter([], [], color=colours[n], label=n)
    if lab:
        axes[0].legend(fontsize=8)
    return axes[0].figure


def plot_confusion(conf, classes: list[str], paper=None, *, title: str = "GHDBN, no labels", ax=None):
    """Heat maps: a confusion matrix (rows predicted, columns actual, each column summing to one)
    and, beside it, the paper's Table I if ``paper`` is given.

    Args:
        conf: ``(C, C)`` confusion matrix.
        classes: the C class names.
        paper: the paper's matrix, drawn beside (ignored when ``ax`` is given).
        title: the first panel's title.
        ax: draw ``conf`` alone into this axes.

    Returns:
        The figure (``ax.figure`` if ``ax`` was given).
    """
    mats = [(np.asarray(conf, dtype=float), title)]
    if mats[0][0].shape != (len(classes), len(classes)):
        raise ValueError(f"conf must be ({len(classes)}, {len(classes)}) for {len(classes)} classes, "
                         f"got shape {mats[0][0].shape}")
    if ax is None:
        if paper is not None:
            mats.append((np.asarray(paper, dtype=float), "paper Table I"))
        fig = _figure((4.3 * len(mats), 3.8))
        axes = [fig.add_subplot(1, len(mats), i + 1) for i in range(len(mats))]
    else:
        axes = [ax]
    for a, (m, t) in zip(axes, mats):
        a.imshow(m, vmin=0, vmax=1, cmap="Blues")
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                a.text(j, i, f"{100 * m[i, j]:.1f}%", ha="center", va="center",
                       color="white" if m[i, j] > 0.5 else "black", fontsize=9)
        a.set_xticks(range(len(classes)), classes)
        a.set_yticks(range(len(classes)), classes)
        a.set_xlabel("actual")
        a.set_ylabel("predicted")
        a.set_title(f"{t}\nmean diagonal {100 * np.nanmean(np.diag(m)):.1f}%", fontsize=9)
    return axes[0].figure


def plot_roc(curves: dict, aucs: dict, baseline: dict | None = None, *, actions=None, ax=None):
    """ROC curves per action (solid: GHDBN; dashed: the supervised baseline if given).

    Args:
        curves: ``{action: {"fpr": [...], "tpr": [...]}}`` (the ``roc`` of a results dict).
        aucs: ``{action: area}``.
        baseline: the baseline's results (its ``roc`` and ``auc``), or None.
        actions: the action names the colours are assigned over (:func:`plot_posterior`).
        ax: draw into this axes instead of a new figure.

    Returns:
        The figure (``ax.figure`` if ``ax`` was given).
    """
    colours = action_colours([*(actions or ()), *curves])
    if ax is None:
        ax = _figure((4.6, 4.2)).add_subplot()
    for name, c in curves.items():
        ax.plot(c["fpr"], c["tpr"], color=colours[name], label=f"{name} (AUC {aucs[name]:.3f})")
        if baseline and name in baseline["roc"]:
            b = baseline["roc"][name]
            ax.plot(b["fpr"], b["tpr"], color=colours[name], ls="--", lw=1,
                    label=f"{name}, hmmlearn (AUC {baseline['auc'][name]:.3f})")
    ax.plot([0, 1], [0, 1], color="0.7", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title("one-vs-rest ROC, test frames", fontsize=9)
    return ax.figure
