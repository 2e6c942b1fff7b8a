"""Imitation experiments: learn from demonstrations, reproduce in random scenes, report (paper IV-B).

:func:`run_experiment` learns the approach-and-dislocate skill from generated 2-D demonstrations
(:func:`.demos.learn_skill`), then imitates it in ``trials`` random configurations of the 2-D
scene (``robot="2d"``) or of the NAO's table (``robot="nao"``), inferring action and target every
time. It writes ``results.json`` (``success_rate``, ``trials``, one outcome per trial; ``filter``:
the XL state filter the performed actions ran, as the filter objects describe themselves;
``structure``: how the skill's XH line up with the demonstrated actions, the same report as
recognition's, :meth:`.demos.LearnedSkill.structure`), a Fig. 6-left strip (``strip.png`` at 150
dpi, :func:`plot_strip`: frames, then P(approach) and P(dislocate) over time), and for the NAO a
video of the first trials from PyBullet's camera (``nao.mp4``).

Success: the learned actions were performed in the demonstrated order (approach, then dislocate,
by the behavioural names of the XH states chosen), nothing is held at the end, and the object lies
within ``tolerance_px`` (10 px; on the NAO, 10 px of the feature map = 10 / ``px_per_m`` m) of
the target.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from ..experiments.figures import save_figure
from .._threads import single_thread
from ..palette import action_colours, scene_colour
from .demos import ACTION_NAMES, LearnedSkill, learn_skill
from .envs import NAO_PX_PER_M, NaoPlane, Plane2D
from .loop import ImitationConfig, Imitator, Run

__all__ = ["run_experiment", "run_trials", "plot_strip", "trial_outcome", "filters_that_ran", "summary_line"]


def trial_outcome(run: Run, env, tolerance_px: float) -> dict:
    """Whether a run succeeded, and what it did (JSON-ready)."""
    dist = float(np.linalg.norm(np.asarray(env.obj) - np.asarray(env.target)))
    order = run.action_names == list(ACTION_NAMES)
    ok = bool(order and not env.held and dist <= tolerance_px)
    return {"success": ok, "actions": run.action_names, "high_states": [a.pairing.high for a in run.actions],
            "aims": run.aims, "right_order": bool(order),
            "final_distance_px": dist, "final_distance_m": dist / env.px_per_unit if env.px_per_unit != 1 else None,
            "frames": int(len(run.hand)), "ended": [a.ended for a in run.actions],
            "state_filters": [a.state_filter for a in run.actions],
            "start": {"hand": run.hand[0].tolist(), "object": run.obj[0].tolist(), "target": run.target.tolist()}}


def run_trials(imitator: Imitator, env, trials: int, seed: int, tolerance_px: float = 10.0, record: int = 1,
               progress: bool = True) -> tuple[list[dict], list[Run]]:
    """Imitate in ``trials`` random configurations; trial i is drawn from ``seed`` and i.

    Args:
        imitator: the imitator.
        env: an environment (:class:`Plane2D` or :class:`NaoPlane`).
        trials: how many.
        seed: the random source of the configurations.
        tolerance_px: success radius, feature-map pixels.
        record: keep frames of the first ``record`` runs.
        progress: tqdm bar.

    Returns:
        Per-trial outcomes and the recorded runs.
    """
    from tqdm.auto import tqdm

    outcomes, runs = [], []
    bar = tqdm(range(trials), desc="imitating", disable=not progress)
    for i in bar:
        env.reset(np.random.default_rng([seed, i]) if isinstance(env, Plane2D)
                  else torch.Generator().manual_seed(seed * 100003 + i))
        if isinstance(env, NaoPlane):
            env.record = i < record
            env.frames = []
        run = imitator.run(env, record=i < record and isinstance(env, Plane2D))
        if isinstance(env, NaoPlane) and i < record:
            run.frames = list(env.frames)
        out = {"trial": i, **trial_outcome(run, env, tolerance_px)}
        outcomes.append(out)
        if i < record:
            runs.append(run)
        bar.set_postfix(success=f"{np.mean([o['success'] for o in outcomes]):.2f}")
    return outcomes, runs


def filters_that_ran(outcomes: list[dict]) -> dict:
    """The ``filter`` block of ``results.json``, from what the performed actions' filters said of themselves.

    ``state_filter`` and its settings are those of the one XL filter every action ran (a list
    ``runs`` of the distinct descriptions, and ``state_filter = "mixed"``, if they differed; ``None``
    if no action ran). Target inference and the recorded P(XH) are exact by construction.
    """
    distinct: list[dict] = []
    for o in outcomes:
        for f in o.get("state_filters", []):
            if f not in distinct:
                distinct.append(f)
    block = dict(distinct[0]) if len(distinct) == 1 else {"state_filter": "mixed" if distinct else None,
                                                          "runs": distinct}
    block.update(target_inference="exact (imagined futures filtered by ActionFilter)",
                 recorded_posterior="exact (P(XH_t | y_1:t) by model.stream())")
    return block


def summary_line(results: dict) -> str:
    """One line saying what ran and how it went: success, the state filter, the skill's structure."""
    f, st = results["filter"], results["structure"]
    name = f["state_filter"] + (f" ({f['num_particles']} particles)" if "num_particles" in f else "")
    return (f"{results['robot']}: success rate {results['success_rate']:.3f} over {results['trials']} trials "
            f"(seed {results['seed']}, {results['seconds']['total']:.1f} s); state filter: {name}; skill structure: "
            f"{st['num_xh']} XH for {st['num_actions']} actions (adjusted Rand {st['adjusted_rand']:.3f}, "
            f"exact: {st['exact']})")


def _draw_2d(ax, snap: dict, config) -> None:
    """One 2-D snapshot (hand, object, target on the table) in the palette's scene colours."""
    from matplotlib.patches import Circle, Rectangle

    ax.set_xlim(0, config.width)
    ax.set_ylim(config.height, 0)
    ax.set_aspect("equal")
    ax.set_facecolor(scene_colour("table"))
    half = config.target_size / 2
    g = snap["target"]
    ax.add_patch(Rectangle((g[0] - half, g[1] - half), 2 * half, 2 * half, color=scene_colour("target")))
    ax.add_patch(Circle(snap["obj"], config.object_radius, color=scene_colour("object")))
    ax.add_patch(Circle(snap["hand"], config.hand_radius, color=scene_colour("hand"), alpha=0.8))
    ax.set_xticks([])
    ax.set_yticks([])


def plot_strip(run: Run, names: list[str], *, config=None, num_frames: int = 6, title: str | None = None,
               ax=None):
    """Fig. 6 (left): frames of one imitation, then P(approach), P(dislocate) over time.

    Built with the object-oriented API (no pyplot state, the backend untouched); save it with
    :func:`~ghdbn_torch.experiments.figures.save_figure`. Colours from :mod:`ghdbn_torch.palette`.

    Args:
        run: a recorded :class:`Run` (frames are 2-D snapshots or camera images).
        names: the action name of each XH.
        config: the 2-D scene config (for drawing snapshots).
        num_frames: frames in the top row.
        title: figure title.
        ax: draw the probability panel alone into this axes instead of a new figure.

    Returns:
        The figure (``ax.figure`` if ``ax`` was given).
    """
    from ..scenes import SceneConfig

    config = config or SceneConfig()
    probs = np.asarray(run.high_probs, dtype=np.float64)
    T = len(probs)
    if probs.ndim != 2 or probs.shape[1] != len(names):
        raise ValueError(f"names must name the run's {probs.shape[-1] if probs.ndim == 2 else '?'} XH states, "
                         f"got {len(names)} names")
    if ax is None:
        from matplotlib.figure import Figure

        picks = np.linspace(0, len(run.frames) - 1, num_frames).round().astype(int) if run.frames else []
        fig = Figure(figsize=(2.0 * num_frames, 4.4), layout="constrained")
        grid = fig.add_gridspec(2, num_frames, height_ratios=[1.3, 1.0]) if len(picks) else None
        for k, t in enumerate(picks):
            top = fig.add_subplot(grid[0, k])
            frame = run.frames[t]
            if isinstance(frame, dict):
                _draw_2d(top, frame, config)
            else:
                top.imshow(frame)
                top.set_xticks([])
                top.set_yticks([])
            top.set_title(f"t = {t}", fontsize=9)
        ax = fig.add_subplot(grid[1, :]) if grid is not None else fig.add_subplot()
        if title:
            fig.suptitle(title, fontsize=10)
    colours = action_colours([*ACTION_NAMES, *names])
    for name in ACTION_NAMES:
        cols = [h for h, n in enumerate(names) if n == name]
        p = probs[:, cols].sum(1) if cols else np.zeros(T)
        ax.plot(np.arange(T), p, color=colours[name], label=f"P({name})")
    for a in run.actions[1:]:
        ax.axvline(a.start, color="grey", ls=":", lw=1)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlim(0, max(T - 1, 1))
    ax.set_xlabel("time step")
    ax.set_ylabel("P(XH)")
    ax.legend(loc="center right", fontsize=8)
    return ax.figure


def run_experiment(robot: str = "2d", trials: int = 100, seed: int = 0, out=None, demos: int = 10,
                   demo_seed: int | None = None, config: ImitationConfig | None = None, record: int = 1,
                   skill: LearnedSkill | None = None, progress: bool = True, fps: float = 25.0) -> dict:
    """Learn the skill, imitate it ``trials`` times, write the results.

    Args:
        robot: ``"2d"`` or ``"nao"``.
        trials: random scenes.
        seed: the random source of the scenes (and, unless ``demo_seed`` is given, of the demos).
        out: output folder (``results.json``, ``strip.png``, ``nao.mp4``); nothing written if None.
        demos: demonstrated activities to learn from.
        demo_seed: the random source of the demonstrations; ``seed`` if None.
        config: loop settings.
        record: runs whose frames are kept (strip figure, video).
        skill: a learned skill to reuse instead of learning one.
        progress: tqdm bars.
        fps: the NAO's control rate.

    Returns:
        The results dictionary (also written to ``out/results.json``).
    """
    if robot not in ("2d", "nao"):
        raise ValueError(f"robot must be '2d' or 'nao', got {robot!r}")
    if not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be a positive int, got {trials!r}")
    t0 = time.perf_counter()
    with single_thread():
        if skill is None:
            skill = learn_skill(demos, seed if demo_seed is None else demo_seed, progress=progress,
                                merge_threshold=None)
        t_learn = time.perf_counter() - t0
        imitator = Imitator(skill, config)
        scene = None
        if robot == "2d":
            env = Plane2D()
            tolerance = 10.0
        else:
            from ..robot import NaoScene

            scene = NaoScene(camera="top", auto_grasp=False, auto_release=False)
            env = NaoPlane(scene, fps=fps)
            tolerance = 10.0
        try:
            outcomes, runs = run_trials(imitator, env, trials, seed, tolerance, record, progress)
        finally:
            if scene is not None:
                scene.close()
    elapsed = time.perf_counter() - t0
    results = {
        "robot": robot, "trials": trials, "seed": seed,
        "success_rate": float(np.mean([o["success"] for o in outcomes])),
        "right_order_rate": float(np.mean([o["right_order"] for o in outcomes])),
        "tolerance_px": tolerance,
        "tolerance_m": tolerance / NAO_PX_PER_M if robot == "nao" else None,
        "filter": filters_that_ran(outcomes),
        "structure": skill.structure(),
        "skill": skill.summary(), "config": vars(imitator.config) if hasattr(imitator.config, "__dict__") else None,
        "seconds": {"learning": t_learn, "total": elapsed},
        "outcomes": outcomes,
    }
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        if runs:
            title = f"{robot}: {', '.join(runs[0].action_names)} (aims: {', '.join(runs[0].aims)})"
            strip = plot_strip(runs[0], skill.names, title=title)
            results["strip"] = str(save_figure(strip, out / "strip.png"))  # PNG, 150 dpi
            if robot == "nao":
                results["video"] = str(_write_video([f for r in runs for f in r.frames], out / "nao.mp4", fps))
        (out / "results.json").write_text(json.dumps(results, indent=1))
    return results


def _write_video(frames: list[np.ndarray], path: Path, fps: float) -> Path:
    from ..robot import VideoRecorder

    with VideoRecorder(path, fps=fps) as rec:
        for f in frames:
            rec.write(f)
    return path
