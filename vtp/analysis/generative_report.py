"""`vtp analyze generative`: every generative probe (Fig. 5) and feature importance, with one report.md.

    vtp analyze generative --ckpt_path CKPT [CKPT ...] [--data DIR] [--split test] [--out DIR]
                           [--max_samples N] [--seed 0] [--horizon 5]

The first checkpoint runs every probe; with several (say latent sizes 16/64/128 of one family), the
sampling-stability probe draws one curve per checkpoint. Writes, in --out (default
<run>/analysis/generative): PROBE.json and PROBE.png per probe, importance.md, summary.json and report.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import torch

from vtp.analysis import generative as gen
from vtp.analysis.importance import feature_importance, importance_markdown, top_groups
from vtp.analysis.loading import load_datamodule, model_normalization
from vtp.data.datamodule import keys_for
from vtp.inference.loading import load_model
from vtp.model.checkpoint import read_checkpoint

PROBES = ("sampling_stability", "action_probes", "synthetic_observations", "synthetic_actions", "rollouts",
          "feature_importance")
TITLES = {
    "sampling_stability": "A. Sampling stability (Fig. 5A)",
    "action_probes": "B. Null and random actions (Fig. 5B)",
    "synthetic_observations": "C. Synthetic observations (Fig. 5C)",
    "synthetic_actions": "D. Synthetic actions (Fig. 5D)",
    "rollouts": "E. Feedback loop (Fig. 5E)",
    "feature_importance": "F. Feature importance",
}


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vtp analyze generative", description=__doc__.split("\n")[0])
    p.add_argument("--ckpt_path", nargs="+", required=True, help="checkpoint(s); the first runs every probe")
    p.add_argument("--data", default=None, help="data folder (default: the one the first checkpoint was trained on)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="default: test")
    p.add_argument("--out", default=None, help="output folder (default: <run of the first checkpoint>/analysis/generative)")
    p.add_argument("--max_samples", type=int, default=None, help="use the first N samples of the split")
    p.add_argument("--seed", type=int, default=0, help="seeds every draw and permutation (default: 0)")
    p.add_argument("--horizon", type=int, default=5, help="rollout steps K (default: 5)")
    p.add_argument("--probes", default=",".join(PROBES), help=f"comma-separated subset of {','.join(PROBES)} (default: all)")
    p.add_argument("--n_latent_samples", default="1,2,4,8,16,32", help="n for sampling stability (default: 1,2,4,8,16,32)")
    p.add_argument("--noise_scales", default="0,0.1,0.5,1,2", help="latent noise scales, x latent std (default: 0,0.1,0.5,1,2)")
    p.add_argument("--grid", type=int, default=5, help="points per action axis for synthetic actions (default: 5)")
    p.add_argument("--example", type=int, default=None, help="index (in the split) of the sample held in D and drawn first in C (default: the largest force)")
    p.add_argument("--vision_feedback", default="hold", choices=("hold", "true"),
                   help="vision input in rollouts of a model without flow output: hold the first frame, or give the true frames (default: hold)")
    p.add_argument("--max_windows", type=int, default=None, help="at most this many rollout start points, a seeded subset (default: all)")
    p.add_argument("--repeats", type=int, default=2, help="permutations per group for permutation importance (default: 2)")
    p.add_argument("--grad_samples", type=int, default=None, help="samples for gradient x input (default: all)")
    p.add_argument("--batch_size", type=int, default=256, help="samples per forward pass (default: 256)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default: 1; 0 keeps torch's default). The probes run many small "
                        "operations: on a shared CPU two threads that wait on each other are many times slower than one")
    p.add_argument("--no_progress", action="store_true")
    return p


class InputError(ValueError):
    """A checkpoint, data folder or option the analysis cannot use: reported in one line."""


def default_out(ckpt: Path) -> Path:
    run = ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent
    return run / "analysis" / "generative"


def _labels(models: list, paths: list[Path]) -> list[str]:
    labels = [gen.model_label(m) for m in models]
    if len(set(labels)) < len(labels):
        labels = [f"{lab} ({p.stem}#{i})" for i, (lab, p) in enumerate(zip(labels, paths))]
    return labels


def _check_normalization(model, dm, path: Path) -> None:
    mine, theirs = model.normalization(), dm.normalization
    if not all(torch.allclose(mine.mean[k], theirs.mean[k].to(mine.mean[k])) and torch.allclose(mine.std[k], theirs.std[k].to(mine.std[k]))
               for k in mine.mean):
        warnings.warn(f"{path}: the model's statistics differ from those of {dm.root} (trained on other data?); the "
                      "batches are standardised with the first model's, each prediction de-normalised with its own",
                      stacklevel=2)


def run(args: argparse.Namespace) -> dict:
    t_start = time.perf_counter()
    threads = torch.get_num_threads()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    try:
        return _run(args, t_start)
    finally:
        torch.set_num_threads(threads)


def _run(args: argparse.Namespace, t_start: float) -> dict:
    probes = [p.strip() for p in args.probes.split(",") if p.strip()]
    if unknown := sorted(set(probes) - set(PROBES)):
        raise InputError(f"unknown probes {unknown}; choose from {list(PROBES)}")
    paths = [Path(p) for p in args.ckpt_path]
    try:
        first = read_checkpoint(paths[0])  # read once: the first model and the data module both come from it
        models = [load_model(paths[0], first)] + [load_model(p) for p in paths[1:]]
    except (FileNotFoundError, ValueError) as err:  # missing, damaged or refused (not weights-only) checkpoints
        raise InputError(str(err)) from err
    model = models[0]
    out = Path(args.out) if args.out else default_out(paths[0])
    out.mkdir(parents=True, exist_ok=True)
    keys = set(gen.ANALYSIS_KEYS)
    for m in models:
        keys |= set(keys_for(m.hparams.inputs, m.hparams.outputs))
    try:
        dm = load_datamodule(paths[0], args.data, batch_size=args.batch_size, num_workers=0, extra_keys=tuple(sorted(keys)),
                             checkpoint=first)
    except (FileNotFoundError, ValueError) as err:
        raise InputError(str(err)) from err
    for m, p in zip(models, paths):
        _check_normalization(m, dm, p)
    progress = not args.no_progress
    data = gen.load_split(dm, args.split, args.max_samples, progress, normalization=model_normalization(model))
    t_loaded = time.perf_counter()
    kw = dict(chunk=args.batch_size, progress=progress)
    examples = None
    if args.example is not None:
        examples = [args.example] + [i for i in gen.default_examples(data, model.normalization(), 2, args.seed) if i != args.example][:1]
    runners = {
        "sampling_stability": lambda: gen.sampling_stability(dict(zip(_labels(models, paths), models)), data,
                                                             [int(n) for n in _floats(args.n_latent_samples)], args.seed, **kw),
        "action_probes": lambda: gen.action_probes(model, data, args.seed, **kw),
        "synthetic_observations": lambda: gen.synthetic_observations(model, data, _floats(args.noise_scales), args.seed,
                                                                     examples, **kw),
        "synthetic_actions": lambda: gen.synthetic_actions(model, data, args.example, args.grid, progress=progress),
        "rollouts": lambda: gen.rollouts(model, data, args.horizon, args.vision_feedback, max_windows=args.max_windows,
                                         seed=args.seed, **kw),
        "feature_importance": lambda: feature_importance(model, data, args.seed, args.repeats, args.grad_samples, **kw),
    }
    results, seconds = {}, {}
    for name in probes:
        t0 = time.perf_counter()
        probe = runners[name]()
        probe.figure.savefig(out / f"{name}.png", dpi=100)
        (out / f"{name}.json").write_text(json.dumps(probe.numbers, indent=1, allow_nan=False))
        if name == "feature_importance":
            (out / "importance.md").write_text(_importance_page(probe.numbers))
        results[name] = probe.numbers
        seconds[name] = time.perf_counter() - t0
        if progress:
            print(f"{name}: {seconds[name]:.1f} s", file=sys.stderr)
    summary = {
        "checkpoints": [str(p) for p in paths], "labels": _labels(models, paths), "data": str(dm.root),
        "split": args.split, "n_samples": len(data), "seed": args.seed, "horizon": args.horizon,
        "model": {"inputs": list(model.hparams.inputs), "outputs": list(model.hparams.outputs),
                  "latent_dim": int(model.hparams.latent_dim)},
        "seconds": {"load": t_loaded - t_start, **seconds, "total": time.perf_counter() - t_start},
        "machine": {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads()},
        "probes": probes, "results": results,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    (out / "report.md").write_text(report_markdown(summary))
    summary["out"] = str(out)
    return summary


# ----------------------------------------------------------------------------------------- report.md


def _f(v, digits: int = 4) -> str:
    return "–" if v is None else f"{v:.{digits}g}"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "| " + " | ".join(["---"] + ["---:"] * (len(head) - 1)) + " |",
            *["| " + " | ".join(r) + " |" for r in rows]]


def _importance_page(numbers: dict) -> str:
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
                  *_table(["modality", "mean latent", *[f"n={n}" for n in ns], "one draw", "std across draws"], rows), ""]
    return lines


def _section_actions(r: dict) -> list[str]:
    mods = list(r["rmse"]["true"])
    rows = [[c, *[f"{_f(r['rmse'][c][m])} ({_f(r['rmse_change_percent'][c][m], 3)}%)" for m in mods],
             *[_f(r["distance_to_input"][c][m]) for m in mods],
             *([", ".join(_f(v, 3) for v in r["arm_distance_to_input"][c].values()), _f(r["arm_distance_to_input_in_std"][c], 3)]
               if "arm_distance_to_input" in r else [])]
            for c in r["conditions"]]
    ref = r["reference"]
    rows.append(["truth s(t+1)", *["–"] * len(mods), *[_f(ref["truth_distance_to_input"][m]) for m in mods],
                 *([", ".join(_f(v, 3) for v in ref["truth_arm_distance_to_input"].values()),
                    _f(ref["truth_arm_distance_to_input_in_std"], 3)] if "arm_distance_to_input" in r else [])])
    head = ["action", *[f"RMSE {m} (change)" for m in mods], *[f"dist. to s(t) {m}" for m in mods],
            *(["dist. q1, q2, q3 (rad, m, m)", "dist. arm (data std)"] if "arm_distance_to_input" in r else [])]
    return ["Null action = zero physical change (normalised); shuffled = the split's actions permuted; gaussian = "
            "the data's mean and std. Distance to s(t): RMSE of the prediction to the input state (flow: to no motion).", "",
            *_table(head, rows), ""]


def _section_observations(r: dict) -> list[str]:
    mods = list(r["divergence"])
    rows = [[_f(s, 3), *[_f(r["divergence"][m][i]) for m in mods], *[_f(r["rmse"][m][i]) for m in mods]]
            for i, s in enumerate(r["scales"])]
    return [f"Noise eps·scale·latent_std added to the encoded mean (latent std over the split, mean {_f(r['latent_std_mean'], 3)}), "
            "true action held. Divergence = RMSE to the clean prediction.", "",
            *_table(["scale", *[f"divergence {m}" for m in mods], *[f"RMSE {m}" for m in mods]], rows), ""]


def _section_synthetic_actions(r: dict) -> list[str]:
    lines = [f"Observation #{r['index']} (episode {r['episode']}, step {r['step']}) held; grid over {r['columns']} x {r['rows']} "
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
    rows = [[str(k + 1), *[f"{_f(r['rmse']['rollout'][m][k])} / {_f(r['rmse']['onestep'][m][k])} / {_f(r['rmse']['persistence'][m][k])}"
                           for m in mods]] for k in range(r["horizon"])]
    lines = [f"{r['n_windows']} windows of {r['horizon']} consecutive steps; fed back: {', '.join(r['fed_back']) or 'nothing'}"
             + (f"; vision without flow output: {r['vision_feedback']} frame" if "vision" not in r["fed_back"] else "") + ".",
             "Cells: closed loop / one-step / persistence RMSE.", "",
             *_table(["k", *mods], rows), ""]
    if "feedback_mismatch" in r:
        lines.append(f"Data check: max |next_proprio(t) - proprio(t+1)| over the windows = {_f(r['feedback_mismatch'], 3)} (standardised).")
    if "vision_rmse" in r and "vision" in r["fed_back"]:
        v = r["vision_rmse"]
        lines.append("Frames fed back (frame t warped by the predicted flow) vs the true frames t+1.., RMSE in [0, 1]: "
                     + ", ".join(_f(x, 3) for x in v["fed_back"]) + "; the first frame held instead: "
                     + ", ".join(_f(x, 3) for x in v["first_frame"]) + ".")
    return [*lines, ""]


def _section_importance(r: dict) -> list[str]:
    cols = [c for c in ("force (all)", "proprio", "flow") if c in r["columns"]]
    rows = [[g if r["visible"][g] else f"{g} (unseen)", *[_f(r["permutation"][g][c], 3) for c in cols],
             *[_f(r["gradient"][g][c], 3) for c in cols]] for g in r["groups"]]
    tops = [f"- {c}: " + ", ".join(f"{g} ({_f(v, 3)})" for g, v in top_groups(r, c)) for c in cols]
    return [f"perm: increase in RMSE when the group is shuffled across the {r['n_inputs']} samples ({r['n_repeats']} seeded "
            f"repeats). grad: mean over {r['gradient_samples']} samples of |sum over the group of dy/dx * x| (x standardised, so "
            "the group's first-order contribution relative to the data mean; for the image a signed sum over its pixels, "
            "which cancels where pixels pull in opposite directions). Physical units (N; rad and m; px). Heat map: each column "
            "scaled by its max. Per-link columns: [importance.md](importance.md), [feature_importance.json](feature_importance.json).",
            "", "Top groups by permutation importance:", *tops, "",
            *_table(["group", *[f"perm {c}" for c in cols], *[f"grad {c}" for c in cols]], rows), ""]


SECTIONS = {
    "sampling_stability": _section_sampling, "action_probes": _section_actions,
    "synthetic_observations": _section_observations, "synthetic_actions": _section_synthetic_actions,
    "rollouts": _section_rollouts, "feature_importance": _section_importance,
}


def report_markdown(summary: dict) -> str:
    s, sec = summary, summary["seconds"]
    model = s["model"]
    lines = [
        "# Generative properties (paper, Fig. 5) and feature importance", "",
        f"- checkpoint: `{s['checkpoints'][0]}`" + (f" (sampling stability also: {', '.join(f'`{c}`' for c in s['checkpoints'][1:])})"
                                                  if len(s["checkpoints"]) > 1 else ""),
        f"- model: {', '.join(model['inputs'])} -> {', '.join(model['outputs'])}, latent {model['latent_dim']}",
        f"- data: `{s['data']}`, split `{s['split']}`, {s['n_samples']} samples; seed {s['seed']}; horizon {s['horizon']}",
        f"- runtime: {sec['total']:.1f} s in all on {s['machine']['cpus']} CPU(s) ({s['machine']['torch_threads']} torch threads): "
        + ", ".join(f"{k} {v:.1f} s" for k, v in sec.items() if k != "total"),
        "- units: proprioception rad and m (RMSE pooled over its 23 channels), force N, flow px; "
        "every prediction from the mean latent unless sampled.", "",
    ]
    for name in s["probes"]:
        lines += [f"## {TITLES[name]}", "", f"![{name}]({name}.png)", "", *SECTIONS[name](s["results"][name]),
                  f"Numbers: [{name}.json]({name}.json)", ""]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    try:
        summary = run(args)
    except InputError as err:
        print(f"vtp analyze generative: error: {err}", file=sys.stderr)
        return 2
    print(f"vtp analyze generative: {summary['out']}/report.md ({summary['seconds']['total']:.1f} s)")
    return 0
