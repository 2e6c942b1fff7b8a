"""Figures of the recognition experiment (PNG, matplotlib, Agg backend).

* :func:`plot_fig5` — paper Fig. 5: a few frames of a composite video above P(XH_t | y_1:t) per
  mapped action over time, the true action drawn as a band;
* :func:`plot_itm` — the learned ITM (XL nodes and edges) in feature space, two projections,
  nodes coloured by the action of the training frames they are nearest to;
* :func:`plot_confusion` — the confusion matrix as a heat map beside the paper's Table I;
* :func:`plot_roc` — one-vs-rest ROC curves per action.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["COLOURS", "colour", "plot_confusion", "plot_fig5", "plot_itm", "plot_roc"]

COLOURS = {"approach": "tab:blue", "dislocate": "tab:orange", "hit": "tab:red", "idle": "tab:gray",
           None: "black"}


_CYCLE = ("tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


def colour(name) -> str:
    """An action's colour: the tabletop actions' fixed ones; other names (a user's own data set) get
    one of a cycle of further colours, the same for a name in every figure of a process run."""
    if name not in COLOURS:
        COLOURS[name] = _CYCLE[(len(COLOURS) - 5) % len(_CYCLE)]
    return COLOURS[name]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> Path:
    """Lay out, write as PNG (80 dpi) and close a figure; returns the path."""
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    _plt().close(fig)
    return Path(path)


def _frames(path, ts) -> list[np.ndarray]:
    import cv2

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


def plot_fig5(video, post: np.ndarray, mapping: list, path, actions: tuple[str, ...], num_frames: int = 6) -> Path:
    """Fig. 5: frames of ``video`` above P(XH) per mapped action, truth as a band.

    Args:
        video: a :class:`~ghdbn_torch.experiments.data.Video` (composite).
        post: ``(T, H)`` its online posterior.
        mapping: XH -> action name (or None).
        path: PNG to write.
        actions: action names, indexed by the video's labels.
        num_frames: how many video frames to show.
    """
    plt = _plt()
    T = len(post)
    ts = np.linspace(0, T - 1, num_frames).round().astype(int).tolist()
    imgs = _frames(video.path, ts)
    fig = plt.figure(figsize=(10, 4.6))
    gs = fig.add_gridspec(2, len(imgs) or 1, height_ratios=[1, 1.6])
    for i, (t, img) in enumerate(zip(ts, imgs)):
        ax = fig.add_subplot(gs[0, i])
        ax.imshow(img)
        ax.set_title(f"#{t}", fontsize=8)
        ax.axis("off")
    ax = fig.add_subplot(gs[1, :])
    for name in dict.fromkeys(m for m in mapping):
        cols = [h for h, m in enumerate(mapping) if m == name]
        ax.plot(post[:, cols].sum(1), color=colour(name), lw=1.6, label=f"P({name or 'unmapped'})")
    for a, s, e in video.segments:
        ax.axvspan(s - 0.5, e - 0.5, ymin=0.0, ymax=0.06, color=colour(a), alpha=0.9)
        ax.text((s + e) / 2, 1.04, a, ha="center", fontsize=8, color=colour(a))
    ax.set_xlim(-0.5, T - 0.5)
    ax.set_ylim(0, 1.1)
    ax.set_xlabel("frame")
    ax.set_ylabel("P(XH | y_1:t)")
    ax.legend(fontsize=8, loc="center right")
    ax.set_title("online P(XH) (band at the bottom: true action)", fontsize=9)
    return _save(fig, path)


def plot_itm(model, mean, std, demos, path, actions: tuple[str, ...]) -> Path:
    """The ITM graph in feature space (original units): the first feature against the second and the
    third (the tabletop's speed against distance variation and angle)."""
    plt = _plt()
    nodes = (model.means.double() * std + mean).numpy()
    adj = model.itm.adjacency.cpu().numpy()
    x = np.concatenate([v.features.numpy() for v in demos])
    lab = np.concatenate([[v.action] * len(v.labels) for v in demos])
    nearest = np.argmin(((x[:, None] - nodes[None]) ** 2).sum(-1), 1)
    owner = [max(set(lab[nearest == k]), key=list(lab[nearest == k]).count) if (nearest == k).any() else None
             for k in range(len(nodes))]
    D = x.shape[1]
    if D == 3:
        names = ("hand speed (px/s)", "distance variation (px/s)", "hand-object angle (rad)")
    else:  # a data set of its own features
        names = tuple(f"feature {j}" for j in range(D))
    if D == 1:  # one feature: against itself, so the nodes lie on the diagonal
        x, nodes, names = np.c_[x, x], np.c_[nodes, nodes], names * 2
    pairs = (1, 2) if D >= 3 else (1,)
    fig, axes = plt.subplots(1, len(pairs), figsize=(5 * len(pairs), 4), squeeze=False)
    axes = axes[0]
    for ax, j in zip(axes, pairs):
        ax.scatter(x[:, 0], x[:, j], s=4, c=[colour(a) for a in lab], alpha=0.15)
        for a, b in zip(*np.nonzero(np.triu(adj))):
            ax.plot(nodes[[a, b], 0], nodes[[a, b], j], color="0.4", lw=0.7)
        ax.scatter(nodes[:, 0], nodes[:, j], s=28, c=[colour(o) for o in owner], edgecolors="k", zorder=3)
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[j])
    for a in sorted(set(lab)):
        axes[0].scatter([], [], c=colour(a), label=a)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"learned ITM: {len(nodes)} XL nodes, {int(np.triu(adj).sum())} edges "
                 "(dots: training frames)", fontsize=10)
    return _save(fig, path)


def plot_confusion(conf, classes: list[str], paper, path, title: str = "GHDBN, no labels") -> Path:
    """Heat maps: this run's confusion matrix and the paper's Table I (rows predicted)."""
    plt = _plt()
    mats = [(np.asarray(conf), title)]
    if paper is not None:
        mats.append((np.asarray(paper), "paper Table I"))
    fig, axes = plt.subplots(1, len(mats), figsize=(4.3 * len(mats), 3.8))
    for ax, (m, t) in zip(np.atleast_1d(axes), mats):
        ax.imshow(m, vmin=0, vmax=1, cmap="Blues")
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                ax.text(j, i, f"{100 * m[i, j]:.1f}%", ha="center", va="center",
                        color="white" if m[i, j] > 0.5 else "black", fontsize=9)
        ax.set_xticks(range(len(classes)), classes)
        ax.set_yticks(range(len(classes)), classes)
        ax.set_xlabel("actual")
        ax.set_ylabel("predicted")
        ax.set_title(f"{t}\nmean diagonal {100 * np.nanmean(np.diag(m)):.1f}%", fontsize=9)
    return _save(fig, path)


def plot_roc(curves: dict, aucs: dict, path, baseline: dict | None = None) -> Path:
    """ROC curves per action (solid: GHDBN; dashed: the supervised baseline if given)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    for name, c in curves.items():
        ax.plot(c["fpr"], c["tpr"], color=colour(name), label=f"{name} (AUC {aucs[name]:.3f})")
        if baseline and name in baseline["roc"]:
            b = baseline["roc"][name]
            ax.plot(b["fpr"], b["tpr"], color=colour(name), ls="--", lw=1,
                    label=f"{name}, hmmlearn (AUC {baseline['auc'][name]:.3f})")
    ax.plot([0, 1], [0, 1], color="0.7", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title("one-vs-rest ROC, test frames", fontsize=9)
    return _save(fig, path)
