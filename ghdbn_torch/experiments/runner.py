"""One full recognition experiment: videos → tracker → features → GHDBN → scores, baseline,
studies, figures and ``results.json``. Used by ``ghdbn experiment recognition`` and ``ghdbn demo``.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .data import prepare_videos
from .protocol import run_baseline_split
from .recognition import PAPER_TABLE, RecognitionConfig, paper_table_text, recognise, video_split

__all__ = ["FIGURES", "run_baseline", "run_experiment"]

FIGURES = ("fig5_posterior.png", "itm_graph.png", "confusion.png", "roc.png")


def run_baseline(data, config: RecognitionConfig, classes=None, num_states: int | None = None) -> dict:
    """The supervised hmmlearn baseline on the same demos and test frames, scored the same way:
    its settings tuned on the training demonstrations (``num_states=None``), or ``num_states``
    diagonal states per action, untuned (:func:`~.protocol.run_baseline_split`)."""
    return run_baseline_split(video_split(data, config.order, classes), seed=config.seed, num_states=num_states)


def run_experiment(config: RecognitionConfig, out, *, data_dir=None, baseline: bool = True, studies: bool = True,
                   figures: bool = True, progress: bool = True, echo=print) -> dict:
    """Run the experiment and write ``out/results.json`` (and figures).

    Args:
        config: the run settings (``seed`` and ``num_videos`` apply to the generated set only).
        out: output folder (generated videos go to ``out/videos``).
        data_dir: a recorded data set (:mod:`.recorded`: your videos or motion capture, labelled by
            segments) to use instead of generating one.
        baseline: also run the supervised hmmlearn baseline (skipped, with a note, if hmmlearn is
            not installed).
        studies: the η sweep, order permutations and idle study.
        figures: write the PNG figures.
        progress: tqdm progress bar over the stages.
        echo: where the table goes (``print``; None for silence).

    Returns:
        The results dict written to ``results.json``.
    """
    from tqdm import tqdm

    out = Path(out)  # made once the data are in hand: a refused data set leaves no empty folder behind
    t_start = time.perf_counter()
    if data_dir is not None:
        from .recorded import count_recordings

        n_track = count_recordings(data_dir)
    else:
        n_track = config.num_videos
    stages = ["track"] * n_track + ["learn+filter"] + ["baseline"] * baseline + \
        ["studies"] * studies + ["figures"] * figures
    bar = tqdm(total=len(stages), desc="recognition", unit="step", disable=not progress)

    def step(name):
        bar.set_postfix_str(name)
        bar.update(1)

    if data_dir is not None:
        from .recorded import load_recorded

        data = load_recorded(data_dir, config.smooth, progress=lambda name: step(f"read {name}"))
        missing = [a for a in config.order if not data.demos((a,))]
        if missing:
            bar.close()
            raise ValueError(f"{data_dir}: no single-action recording of {missing} to learn from; the order is "
                             f"{list(config.order)}")
        out.mkdir(parents=True, exist_ok=True)
    else:
        out.mkdir(parents=True, exist_ok=True)
        data = prepare_videos(config.seed, out / "videos", config.num_videos, config.smooth,
                              progress=lambda name: step(f"tracked {name}"))
    res = recognise(data, config, keep_posteriors=True, baseline=baseline)
    step("learned and filtered")
    state = res.pop("state")
    classes = list(config.order)
    results = {
        "experiment": "recognition (paper IV-A, Table I)",
        "config": config.to_dict(),
        "data": "generated" if data_dir is None else str(data_dir),
        "split": {"train": [v.name for v in data.demos(config.order)], "test": [v.name for v in data.tests()],
                  "train_actions": [v.action for v in data.demos(config.order)],
                  "note": "train = single-action videos learned in order without labels; test = composite "
                          "videos filtered online; idle test frames are not in the confusion matrix"},
        "classes": classes,
        **{k: res[k] for k in ("naming", "confusion", "mean_diagonal", "mean_diagonal_oracle_naming", "mapping",
                               "structure", "notes", "auc", "frames", "mean_diagonal_by_lag", "num_high_states",
                               "num_low_states", "idle", "unscored", "learning", "scaling", "settings",
                               "growth_selected", "tuned", "refined")},
        "num_xh": res["num_high_states"], "num_xl": res["num_low_states"],
        "paper": PAPER_TABLE,
        "tracker_hand_error_px": _nanmean([v.hand_error for v in data.videos]),
        "timings": {**{f"{k}_s": v for k, v in data.timings.items()}, **res["timings"]},
    }
    state.model.save(out / "model.safetensors")
    if baseline:
        results["baseline"] = res["baseline"]
        if "timings" in res["baseline"]:
            results["timings"]["baseline_s"] = sum(res["baseline"]["timings"].values())
        step("baseline")
    if studies:
        from .studies import eta_sweep, idle_study, order_study

        t0 = time.perf_counter()
        results["studies"] = {"eta": eta_sweep(data, config), "order": order_study(data, config),
                              "idle": idle_study(data, config) if data.demos(("idle",)) else
                              {"skipped": "the data set has no single idle recording"}}
        results["timings"]["studies_s"] = time.perf_counter() - t0
        step("studies")
    if figures:
        from . import figures as fg

        t0 = time.perf_counter()
        tests = data.tests()
        k = int(np.argmax([len(v.segments) * 1000 + len(v.labels) for v in tests]))
        acts, base = list(data.actions), results.get("baseline")
        figs = (fg.plot_posterior(state.posteriors[k], res["mapping"], video=tests[k], actions=acts),
                fg.plot_itm(state.model, data.demos(config.order), mean=state.mean, std=state.std, actions=acts),
                fg.plot_confusion(res["confusion"], classes, PAPER_TABLE["confusion"] if classes == list(
                    PAPER_TABLE["classes"]) else None),
                fg.plot_roc(res["roc"], res["auc"], base if base and "roc" in base else None, actions=acts))
        for fig, name in zip(figs, FIGURES):
            fg.save_figure(fig, out / name)  # PNG, 150 dpi
        results["figures"] = list(FIGURES)
        results["fig5_video"] = tests[k].name
        results["timings"]["figures_s"] = time.perf_counter() - t0
        step("figures")
    bar.close()
    results["roc"] = res["roc"]
    results["timings"]["total_s"] = time.perf_counter() - t_start
    with open(out / "results.json", "w") as f:
        json.dump(results, f, indent=1)
    if echo is not None:
        echo(summary_text(results))
    return results


def _nanmean(values) -> float | None:
    """Mean of the finite values (None if there is none: recorded data has no ground truth)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else None


def summary_text(results: dict) -> str:
    """The printed report: the side-by-side table, baseline, mapping, idle, timings."""
    lines = [paper_table_text(results["confusion"], results["classes"], title="GHDBN, no labels")]
    oracle = 100 * results["mean_diagonal_oracle_naming"]
    lines.append(f"XH named from the training demonstrations only; naming each XH after the test frames it "
                 f"claims (an upper bound, test labels used) would give {oracle:.2f}%")
    st = results["structure"]
    lines.append(f"structure: {st['num_xh']} XH for {st['num_actions']} actions "
                 f"({'exact' if st['exact'] else 'not exact'}, adjusted Rand {st['adjusted_rand']:.3f}); "
                 "demonstrations -> XH: " + ", ".join(f"{a} {h}" for a, h in st["assignment"]))
    lines.append(f"XH states: {results['num_xh']} (named {results['mapping']}), XL states: {results['num_xl']}")
    settings = results.get("settings")
    if settings is not None:
        chosen = (results.get("growth_selected") or {}).get("growth")
        tuned = (results.get("tuned") or {}).get("chosen")
        picks = ([f"growth={chosen!r}"] if chosen else []) + ([f"settings {tuned!r}"] if tuned else [])
        lines.append("learning settings: " + (", ".join(f"{k}={v!r}" for k, v in settings.items()) or "GHDBN defaults")
                     + (f" (cross-validation chose {' and '.join(picks)})" if picks else ""))
        refined = results.get("refined")
        if refined:
            lines.append("each XH's own chain, fitted by Baum-Welch to its demonstrations (refine): XL states per XH "
                         + ", ".join(str(f["states"]) for f in refined["fits"]) + "; topology per XH "
                         + ", ".join(str(f.get("topology", refined.get("topology", "complete")))
                                     for f in refined["fits"]))
    for n in results["notes"]:
        lines.append(f"note: {n}")
    lines.append("ROC AUC: " + ", ".join(f"{k} {v:.3f}" for k, v in results["auc"].items()))
    b = results.get("baseline")
    if b and "mean_diagonal" in b:
        st = b["settings"]
        lines.append(f"supervised hmmlearn baseline (settings tuned on the training demonstrations: "
                     f"{st['states_per_class']} states per action, {st['covariance_type']} covariances, switch "
                     f"{st['switch']}): mean diagonal {100 * b['mean_diagonal']:.2f}% "
                     f"(ours {100 * results['mean_diagonal']:.2f}%)")
    elif b:
        lines.append(f"baseline: {b['skipped']}")
    lags = results.get("mean_diagonal_by_lag")
    if lags:
        names = {"0": "online", "offline": "offline"}
        lines.append("classified late (fixed-lag smoothing, same XH naming): " + ", ".join(
            f"{names.get(k, k + ' frames late')} {100 * v:.2f}%" for k, v in lags.items()))
    idle = results["idle"]
    if idle.get("frames"):
        lines.append("idle test frames (" + str(idle["frames"]) + ") read as: " + ", ".join(
            f"{k} {100 * v:.0f}%" for k, v in idle.items() if k != "frames"))
    t = results["timings"]
    lines.append(f"time: total {t['total_s']:.1f} s (track {t['track_s']:.1f}, learn {t['learn_s']:.2f}, filter "
                 f"{t['filter_ms_per_frame']:.2f} ms/frame)")
    return "\n".join(lines)
