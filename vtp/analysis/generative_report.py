"""`vtp analyze generative`: every generative probe (Fig. 5) and feature importance, with one report.md.

``run`` takes one checkpoint or several: the first runs every probe; with several (say latent sizes 16/64/128
of one family), the sampling-stability probe draws one curve per checkpoint. It writes, in its output folder
(default <run>/analysis/generative): PROBE.json and PROBE.png per probe, importance.md, summary.json and
report.md, whose sections ``report_markdown`` writes from the probes' numbers.
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import torch

from vtp.analysis import generative as gen
from vtp.analysis.importance import feature_importance, importance_markdown, top_groups, whole_columns
from vtp.analysis.loading import InputError, analysis_folder, load_datamodule, model_normalization
from vtp.analysis.rollouts import rollouts
from vtp.analysis.split_data import (
    ANALYSIS_KEYS,
    DEFAULT_N_SAMPLES,
    DEFAULT_SCALES,
    default_examples,
    load_split,
    model_label,
)
from vtp.core.files import output_folder, save_figure, write_text
from vtp.core.modalities import keys_for
from vtp.inference.loading import load_model
from vtp.model.checkpoint import read_checkpoint

PROBES = ("sampling_stability", "action_probes", "synthetic_observations", "synthetic_actions", "rollouts",
          "feature_importance")


def default_out(ckpt: Path) -> Path:
    """``<run>/analysis/generative`` (``vtp.analysis.loading.analysis_folder``)."""
    return analysis_folder(ckpt, "generative")


def _labels(models: list, paths: list[Path]) -> list[str]:
    labels = [model_label(m) for m in models]
    if len(set(labels)) < len(labels):
        labels = [f"{lab} ({p.stem}#{i})" for i, (lab, p) in enumerate(zip(labels, paths))]
    return labels


def _check_normalization(model, dm, path: Path) -> None:
    mine, theirs = model.normalization(), dm.statistics
    if not all(torch.allclose(mine.mean[k], theirs.mean[k].to(mine.mean[k]))
               and torch.allclose(mine.std[k], theirs.std[k].to(mine.std[k])) for k in mine.mean):
        warnings.warn(f"{path}: the model's statistics differ from those of {dm.root} (trained on other data?); the "
                      "batches are standardised with the first model's, each prediction de-normalised with its own",
                      stacklevel=2)


def run(ckpt_path: Sequence[str | Path], data: str | Path | None = None, split: str = "test",
        out: str | Path | None = None, *, max_samples: int | None = None, seed: int = 0, horizon: int = 5,
        probes: Sequence[str] = PROBES, n_latent_samples: Sequence[int] = DEFAULT_N_SAMPLES,
        noise_scales: Sequence[float] = DEFAULT_SCALES, grid: int = 5, example: int | None = None,
        vision_feedback: str = "hold", max_windows: int | None = None, repeats: int = 2,
        grad_samples: int | None = None, batch_size: int = 256, threads: int = 1, progress: bool = True) -> dict:
    """Run ``probes`` on the checkpoints and write their files, summary.json and report.md.

    Args:
        ckpt_path: checkpoints; the first runs every probe, all of them draw a sampling-stability curve.
        data: a `vtp data` folder; None: the one the first checkpoint was trained on.
        split: train, val or test.
        out: the output folder; None: ``default_out`` of the first checkpoint.
        max_samples: the first N samples of the split; None: all.
        seed: seeds every draw and permutation.
        horizon: rollout steps K.
        probes: a subset of ``PROBES``, run in the order given.
        n_latent_samples: n for sampling stability.
        noise_scales: latent noise scales of the synthetic observations, times the latent std.
        grid: points per action axis of the synthetic actions.
        example: the index (in the split) of the sample held in D and drawn first in C; None: the largest force.
        vision_feedback: vision input of rollouts of a model without flow output: "hold" the first frame, or
            give the "true" frames.
        max_windows: at most this many rollout start points, a seeded subset; None: all.
        repeats: permutations per group of permutation importance.
        grad_samples: samples of gradient x input; None: all.
        batch_size: samples per forward pass.
        threads: torch CPU threads meanwhile; 0 keeps torch's.
        progress: progress bars, and each probe's seconds on stderr.

    Returns:
        The summary written as summary.json, with the folder written as ``"out"``.

    Raises:
        InputError: a checkpoint, data folder or probe the analysis cannot use, in one line.
    """
    t_start = time.perf_counter()
    previous = torch.get_num_threads()
    if threads > 0:
        torch.set_num_threads(threads)
    try:
        return _run(t_start, ckpt_path, data, split, out, max_samples=max_samples, seed=seed, horizon=horizon,
                    probes=probes, n_latent_samples=n_latent_samples, noise_scales=noise_scales, grid=grid,
                    example=example, vision_feedback=vision_feedback, max_windows=max_windows, repeats=repeats,
                    grad_samples=grad_samples, batch_size=batch_size, progress=progress)
    finally:
        torch.set_num_threads(previous)


def _run(t_start: float, ckpt_path, data, split, out, *, max_samples, seed, horizon, probes, n_latent_samples,
         noise_scales, grid, example, vision_feedback, max_windows, repeats, grad_samples, batch_size,
         progress) -> dict:
    probes = list(probes)
    if unknown := sorted(set(probes) - set(PROBES)):
        raise InputError(f"unknown probes {unknown}; choose from {list(PROBES)}")
    paths = [Path(p) for p in ckpt_path]
    try:
        first = read_checkpoint(paths[0])  # read once: the first model and the data module both come from it
        models = [load_model(paths[0], first)] + [load_model(p) for p in paths[1:]]
    except (FileNotFoundError, ValueError) as err:  # missing, damaged or refused (not weights-only) checkpoints
        raise InputError(str(err)) from err
    model = models[0]
    out = output_folder(Path(out) if out else default_out(paths[0]))
    keys = set(ANALYSIS_KEYS)
    for m in models:
        keys |= set(keys_for(m.inputs, m.outputs))
    try:
        dm = load_datamodule(paths[0], data, batch_size=batch_size, num_workers=0, extra_keys=tuple(sorted(keys)),
                             checkpoint=first)
    except (FileNotFoundError, ValueError) as err:
        raise InputError(str(err)) from err
    for m, p in zip(models, paths):
        _check_normalization(m, dm, p)
    samples = load_split(dm, split, max_samples, progress, normalization=model_normalization(model))
    t_loaded = time.perf_counter()
    kw = dict(chunk=batch_size, progress=progress)
    examples = None
    if example is not None:
        examples = [example] + [i for i in default_examples(samples, model.normalization(), 2, seed)
                                if i != example][:1]
    runners = {
        "sampling_stability": lambda: gen.sampling_stability(dict(zip(_labels(models, paths), models)), samples,
                                                             [int(n) for n in n_latent_samples], seed, **kw),
        "action_probes": lambda: gen.action_probes(model, samples, seed, **kw),
        "synthetic_observations": lambda: gen.synthetic_observations(model, samples, list(noise_scales), seed,
                                                                     examples, **kw),
        "synthetic_actions": lambda: gen.synthetic_actions(model, samples, example, grid, progress=progress),
        "rollouts": lambda: rollouts(model, samples, horizon, vision_feedback, max_windows=max_windows,
                                         seed=seed, **kw),
        "feature_importance": lambda: feature_importance(model, samples, seed, repeats, grad_samples, **kw),
    }
    results, seconds = {}, {}
    for name in probes:
        t0 = time.perf_counter()
        probe = runners[name]()
        save_figure(probe.figure, out / f"{name}.png", dpi=100)
        write_text(out / f"{name}.json", json.dumps(probe.numbers, indent=1, allow_nan=False))
        if name == "feature_importance":
            write_text(out / "importance.md", importance_page(probe.numbers))
        results[name] = probe.numbers
        seconds[name] = time.perf_counter() - t0
        if progress:
            print(f"{name}: {seconds[name]:.1f} s", file=sys.stderr)
    summary = {
        "checkpoints": [str(p) for p in paths], "labels": _labels(models, paths), "data": str(dm.root),
        "split": split, "n_samples": len(samples), "seed": seed, "horizon": horizon,
        "model": {"inputs": list(model.inputs), "outputs": list(model.outputs),
                  "latent_dim": int(model.network.latent_dim), "robot": model.layout.describe(),
                  "proprio_channels": len(model.layout.proprio)},
        "seconds": {"load": t_loaded - t_start, **seconds, "total": time.perf_counter() - t_start},
        "machine": {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads()},
        "probes": probes, "results": results,
    }
    write_text(out / "summary.json", json.dumps(summary, indent=1, allow_nan=False))
    write_text(out / "report.md", report_markdown(summary))
    summary["out"] = str(out)
    return summary


# ----------------------------------------------------------------------------------------- report.md

TITLES = {
    "sampling_stability": "A. Sampling stability (Fig. 5A)",
    "action_probes": "B. Null and random actions (Fig. 5B)",
    "synthetic_observations": "C. Synthetic observations (Fig. 5C)",
    "synthetic_actions": "D. Synthetic actions (Fig. 5D)",
    "rollouts": "E. Feedback loop (Fig. 5E)",
    "feature_importance": "F. Feature importance",
}


def _f(v, digits: int = 4) -> str:
    return "–" if v is None else f"{v:.{digits}g}"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "| " + " | ".join(["---"] + ["---:"] * (len(head) - 1)) + " |",
            *["| " + " | ".join(r) + " |" for r in rows]]


def importance_page(numbers: dict) -> str:
    """importance.md: the full feature-importance table, per output column."""
    return "\n".join([
        "# Feature importance, full table", "",
        "Per output column: `perm` = increase in RMSE when the group is shuffled across samples (physical units: "
        "N, rad/m, px), `grad` = mean over samples of the group's summed |grad x input| (same units). "
        "(unseen) marks groups of a modality the model does not take as input: zero by construction.", "",
        importance_markdown(numbers), "",
    ])


def _section_sampling(r: dict) -> list[str]:
    lines = []
    for label, res in r["models"].items():
        ns = res["n_samples"]
        rows = [[m, _f(v["rmse_mean_latent"]), *[_f(x) for x in v["rmse_avg_of_n"]],
                 f"{_f(v['rmse_single_draw'])} ± {_f(v['rmse_single_draw_std'], 2)}", _f(v["spread_std"])]
                for m, v in res["modalities"].items()]
        lines += [f"**{label}** (mean posterior std {_f(res['posterior_std_mean'], 3)}):", "",
                  *_table(["modality", "mean latent", *[f"n={n}" for n in ns], "one draw", "std across draws"], rows),
                  ""]
    return lines


def _section_actions(r: dict) -> list[str]:
    mods = list(r["rmse"]["true"])
    rows = [[c, *[f"{_f(r['rmse'][c][m])} ({_f(r['rmse_change_percent'][c][m], 3)}%)" for m in mods],
             *[_f(r["distance_to_input"][c][m]) for m in mods],
             *([", ".join(_f(v, 3) for v in r["arm_distance_to_input"][c].values()),
                _f(r["arm_distance_to_input_in_std"][c], 3)] if "arm_distance_to_input" in r else [])]
            for c in r["conditions"]]
    ref = r["reference"]
    rows.append(["truth s(t+1)", *["–"] * len(mods), *[_f(ref["truth_distance_to_input"][m]) for m in mods],
                 *([", ".join(_f(v, 3) for v in ref["truth_arm_distance_to_input"].values()),
                    _f(ref["truth_arm_distance_to_input_in_std"], 3)] if "arm_distance_to_input" in r else [])])
    head = ["action", *[f"RMSE {m} (change)" for m in mods], *[f"dist. to s(t) {m}" for m in mods],
            *([f"dist. {', '.join(r['arm_joints'])} ({', '.join(r['arm_units'])})", "dist. arm (data std)"]
              if "arm_distance_to_input" in r else [])]
    return ["Null action = zero physical change (normalised); shuffled = the split's actions permuted; gaussian = "
            "the data's mean and std. Distance to s(t): RMSE of the prediction to the input state (flow: to no "
            "motion).", "",
            *_table(head, rows), ""]


def _section_observations(r: dict) -> list[str]:
    mods = list(r["divergence"])
    rows = [[_f(s, 3), *[_f(r["divergence"][m][i]) for m in mods], *[_f(r["rmse"][m][i]) for m in mods]]
            for i, s in enumerate(r["scales"])]
    return [f"Noise eps·scale·latent_std added to the encoded mean (latent std over the split, mean "
            f"{_f(r['latent_std_mean'], 3)}), "
            "true action held. Divergence = RMSE to the clean prediction.", "",
            *_table(["scale", *[f"divergence {m}" for m in mods], *[f"RMSE {m}" for m in mods]], rows), ""]


def _section_synthetic_actions(r: dict) -> list[str]:
    lines = [f"Observation #{r['index']} (episode {r['episode']}, step {r['step']}) held; grid over "
             f"{r['columns']} x {r['rows']} "
             f"({r['grid']}x{r['grid']}, split min..max), other component at the split median; its true action: "
             + ", ".join(f"{k} {_f(v, 3)}" for k, v in r["true_action"].items()) + "."]
    if "total_force" in r:
        flat = [v for row in r["total_force"] for v in row]
        lines.append(f"Predicted total force over the grid: {_f(min(flat), 3)} .. {_f(max(flat), 3)} N "
                     f"(true total force at t+1 for the true action: {_f(sum(r['true_next_force']), 3)} N).")
    if "flow_rms" in r:
        flat = [v for row in r["flow_rms"] for v in row]
        lines.append(f"Predicted flow RMS over the grid: {_f(min(flat), 3)} .. {_f(max(flat), 3)} px.")
    lines.append("")
    if "sweeps" in r:
        rows = [[name, _f(s["gain"], 3), _f(s["data_gain"], 3)] for name, s in r["sweeps"].items()]
        lines += ["Each component swept alone: slope of the predicted joint change against the commanded change "
                  "(1 = the arm follows the command), beside the same slope in the data:", "",
                  *_table(["action", "predicted gain", "data gain"], rows), ""]
    return lines


def _section_rollouts(r: dict) -> list[str]:
    mods = list(r["rmse"]["rollout"])
    rmse = r["rmse"]
    rows = [[str(k + 1), *[" / ".join(_f(rmse[kind][m][k]) for kind in ("rollout", "onestep", "persistence"))
                           for m in mods]] for k in range(r["horizon"])]
    held = f"; vision without flow output: {r['vision_feedback']} frame" if "vision" not in r["fed_back"] else ""
    lines = [f"{r['n_windows']} windows of {r['horizon']} consecutive steps; fed back: "
             f"{', '.join(r['fed_back']) or 'nothing'}{held}.",
             "Cells: closed loop / one-step / persistence RMSE.", "",
             *_table(["k", *mods], rows), ""]
    if "feedback_mismatch" in r:
        lines.append("Data check: max |next_proprio(t) - proprio(t+1)| over the windows = "
                     f"{_f(r['feedback_mismatch'], 3)} (standardised).")
    if "vision_rmse" in r and "vision" in r["fed_back"]:
        v = r["vision_rmse"]
        lines.append("Frames fed back (frame t warped by the predicted flow) vs the true frames t+1.., RMSE in [0, 1]: "
                     + ", ".join(_f(x, 3) for x in v["fed_back"]) + "; the first frame held instead: "
                     + ", ".join(_f(x, 3) for x in v["first_frame"]) + ".")
    return [*lines, ""]


def _section_importance(r: dict) -> list[str]:
    cols = whole_columns(r)
    rows = [[g if r["visible"][g] else f"{g} (unseen)", *[_f(r["permutation"][g][c], 3) for c in cols],
             *[_f(r["gradient"][g][c], 3) for c in cols]] for g in r["groups"]]
    tops = [f"- {c}: " + ", ".join(f"{g} ({_f(v, 3)})" for g, v in top_groups(r, c)) for c in cols]
    return [f"perm: increase in RMSE when the group is shuffled across the {r['n_inputs']} samples "
            f"({r['n_repeats']} seeded repeats). grad: mean over {r['gradient_samples']} samples of |sum over the "
            "group of dy/dx * x| (x standardised, so the group's first-order contribution relative to the data mean; "
            "for the image a signed sum over its pixels, which cancels where pixels pull in opposite directions). "
            "Physical units (N; rad and m; px). Heat map: each column scaled by its max. Per-link columns: "
            "[importance.md](importance.md), [feature_importance.json](feature_importance.json).",
            "", "Top groups by permutation importance:", *tops, "",
            *_table(["group", *[f"perm {c}" for c in cols], *[f"grad {c}" for c in cols]], rows), ""]


SECTIONS = {
    "sampling_stability": _section_sampling, "action_probes": _section_actions,
    "synthetic_observations": _section_observations, "synthetic_actions": _section_synthetic_actions,
    "rollouts": _section_rollouts, "feature_importance": _section_importance,
}


def report_markdown(summary: dict) -> str:
    """report.md: the run's settings, then one section per probe with its figure, table and JSON."""
    s, sec = summary, summary["seconds"]
    model = s["model"]
    others = ", ".join(f"`{c}`" for c in s["checkpoints"][1:])
    also = f" (sampling stability also: {others})" if len(s["checkpoints"]) > 1 else ""
    lines = [
        "# Generative properties (paper, Fig. 5) and feature importance", "",
        f"- checkpoint: `{s['checkpoints'][0]}`" + also,
        f"- model: {', '.join(model['inputs'])} -> {', '.join(model['outputs'])}, latent {model['latent_dim']}; "
        f"trained on {model['robot']}",
        f"- data: `{s['data']}`, split `{s['split']}`, {s['n_samples']} samples; seed {s['seed']}; "
        f"horizon {s['horizon']}",
        f"- runtime: {sec['total']:.1f} s in all on {s['machine']['cpus']} CPU(s) "
        f"({s['machine']['torch_threads']} torch threads): "
        + ", ".join(f"{k} {v:.1f} s" for k, v in sec.items() if k != "total"),
        f"- units: proprioception rad and m (RMSE pooled over its {model['proprio_channels']} channels), force N, "
        "flow px; every prediction from the mean latent unless sampled.", "",
    ]
    for name in s["probes"]:
        lines += [f"## {TITLES[name]}", "", f"![{name}]({name}.png)", "", *SECTIONS[name](s["results"][name]),
                  f"Numbers: [{name}.json]({name}.json)", ""]
    return "\n".join(lines)
