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
from vtp.analysis.generative_markdown import importance_page, report_markdown
from vtp.analysis.importance import feature_importance
from vtp.analysis.loading import load_datamodule, model_normalization
from vtp.core.args import ArgumentParser, comma_list, integer, number
from vtp.core.files import output_folder, save_figure, write_text
from vtp.core.modalities import keys_for
from vtp.inference.loading import load_model
from vtp.model.checkpoint import read_checkpoint

PROBES = ("sampling_stability", "action_probes", "synthetic_observations", "synthetic_actions", "rollouts",
          "feature_importance")


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="vtp analyze generative", description=__doc__.split("\n")[0])
    p.add_argument("--ckpt_path", nargs="+", required=True, help="checkpoint(s); the first runs every probe")
    p.add_argument("--data", default=None, help="data folder (default: the one the first checkpoint was trained on)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="default: test")
    p.add_argument("--out", default=None, help="output folder (default: <run of the first checkpoint>/analysis/generative)")
    p.add_argument("--max_samples", type=integer(min=1), default=None, help="use the first N samples of the split")
    p.add_argument("--seed", type=integer(min=0), default=0, help="seeds every draw and permutation (default: 0)")
    p.add_argument("--horizon", type=integer(min=1), default=5, help="rollout steps K (default: 5)")
    p.add_argument("--probes", default=",".join(PROBES), help=f"comma-separated subset of {','.join(PROBES)} (default: all)")
    p.add_argument("--n_latent_samples", type=comma_list(integer(min=1)), default="1,2,4,8,16,32", help="n for sampling stability (default: 1,2,4,8,16,32)")
    p.add_argument("--noise_scales", type=comma_list(number(min=0)), default="0,0.1,0.5,1,2", help="latent noise scales, x latent std (default: 0,0.1,0.5,1,2)")
    p.add_argument("--grid", type=integer(min=2), default=5, help="points per action axis for synthetic actions (default: 5)")
    p.add_argument("--example", type=integer(min=0), default=None, help="index (in the split) of the sample held in D and drawn first in C (default: the largest force)")
    p.add_argument("--vision_feedback", default="hold", choices=("hold", "true"),
                   help="vision input in rollouts of a model without flow output: hold the first frame, or give the true frames (default: hold)")
    p.add_argument("--max_windows", type=integer(min=1), default=None, help="at most this many rollout start points, a seeded subset (default: all)")
    p.add_argument("--repeats", type=integer(min=1), default=2, help="permutations per group for permutation importance (default: 2)")
    p.add_argument("--grad_samples", type=integer(min=1), default=None, help="samples for gradient x input (default: all)")
    p.add_argument("--batch_size", type=integer(min=1), default=256, help="samples per forward pass (default: 256)")
    p.add_argument("--threads", type=integer(min=0), default=1,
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
    out = output_folder(Path(args.out) if args.out else default_out(paths[0]))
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
        "split": args.split, "n_samples": len(data), "seed": args.seed, "horizon": args.horizon,
        "model": {"inputs": list(model.hparams.inputs), "outputs": list(model.hparams.outputs),
                  "latent_dim": int(model.hparams.latent_dim), "robot": model.layout.describe(),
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


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    try:
        summary = run(args)
    except InputError as err:
        print(f"vtp analyze generative: error: {err}", file=sys.stderr)
        return 2
    print(f"vtp analyze generative: {summary['out']}/report.md ({summary['seconds']['total']:.1f} s)")
    return 0
