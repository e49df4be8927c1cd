"""`vtp analyze latent`: Table 1 and Fig. 4 of the paper for one trained checkpoint.

    vtp analyze latent --ckpt_path runs/vision_prop/version_0/checkpoints/last.ckpt [--split test] [--out DIR]

Writes to ``--out`` (default ``<run>/analysis/latent``, ``<run>`` being the folder above ``checkpoints/``):

- ``fig4_tsne.png`` (A and B side by side), ``fig4a_encoded_tsne.png``, ``fig4b_conditioned_tsne.png``,
  ``fig4c_distance_force.png``, ``pca_spectrum.png``, ``tsne_sweep.png``;
- ``latent.json``: MI per space and the gain, the t-SNE sweeps with the perplexity and rule that ran, PCA
  spectra, the binned distance/force statistics, the checkpoint and the model's modalities;
- ``table1.md``: this model's cells of Table 1 (encoded MI, conditioned as a gain in percent);
- ``latents.npz``: the latents, forces, episode/step ids and t-SNE embeddings, for re-plotting.

The pieces are shared with ``vtp.training.callbacks.LatentSpaceMonitor`` and the sweep's MI:
``ordered_batches`` (a split in its fixed shard order) and
``collect_latents`` (mean latents under no_grad), both in vtp.analysis.loading,
and ``latent_results`` here (the numbers from arrays; their figures: `latent_plots.latent_figures`).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from vtp.analysis import latent_plots
from vtp.analysis.latent import (
    DEFAULT_PERPLEXITIES,
    FORCE_SUMMARIES,
    PERPLEXITY_RULES,
    TsneResult,
    distance_force_bins,
    force_summary,
    mi_table,
    pca_spectrum,
    select_perplexity,
    subsample_indices,
    tsne_sweep,
)
from vtp.analysis.latent_plots import latent_figures
from vtp.analysis.latent_tables import results_json, table1_markdown
from vtp.analysis.loading import (  # noqa: F401  (Latents, MissingForce, split_size: this module's API too)
    Latents,
    MissingForce,
    analysis_keys,
    collect_latents,
    model_normalization,
    ordered_batches,
    split_size,
)
from vtp.core.args import ArgumentParser, integer, number
from vtp.core.cases import modality_label
from vtp.core.filenames import DATASET_MANIFEST
from vtp.core.files import atomic_file, output_folder, write_text
from vtp.core.schema import CONTACT_THRESHOLD_N

SPACES = ("encoded", "conditioned")
FORCE_LABELS = {"total": "total force [N]", "max": "max link force [N]"}
FIGURE_FILES = {
    "fig4_tsne": "fig4_tsne.png",
    "fig4a_encoded_tsne": "fig4a_encoded_tsne.png",
    "fig4b_conditioned_tsne": "fig4b_conditioned_tsne.png",
    "fig4c_distance_force": "fig4c_distance_force.png",
    "pca_spectrum": "pca_spectrum.png",
    "tsne_sweep": "tsne_sweep.png",
}


# ----------------------------------------------------------------------------------------- analysis


def _tsne_sweep_steps(latents: np.ndarray, perplexities: Sequence[float], rule: str, max_points: int, seed: int,
                      n_iter: int | None, bar: tqdm | None) -> TsneResult:
    """``vtp.analysis.latent.tsne_sweep``, one perplexity at a time so that a progress bar can follow."""
    n = min(len(latents), max_points)
    requested = sorted({float(p) for p in perplexities})
    valid = [p for p in requested if p < n]
    if not valid:  # the fallback perplexity: let tsne_sweep handle (and record) it
        result = tsne_sweep(latents, requested, rule, max_points, seed, n_iter)
        if bar is not None:
            bar.update(1)
        return result
    records, embeddings, indices = [], {}, subsample_indices(len(latents), max_points, seed)
    for p in valid:
        one = tsne_sweep(latents, [p], rule, max_points, seed, n_iter)
        records.extend(one.records)
        embeddings[p] = one.embedding
        if bar is not None:
            bar.update(1)
    chosen = select_perplexity(records, rule, n)
    return TsneResult(chosen, rule, embeddings[chosen], indices, records, n, [p for p in requested if p >= n], False)


def n_tsne_runs(n_samples: int, perplexities: Sequence[float], max_points: int) -> int:
    n = min(n_samples, max_points)
    return max(1, len([p for p in set(map(float, perplexities)) if p < n]))


def latent_results(latents: Latents, force_summary_how: str = "total", perplexities: Sequence[float] = DEFAULT_PERPLEXITIES,
                   tsne_rule: str = "penalized", tsne_max_points: int = 2000, tsne_iter: int | None = None, seed: int = 0,
                   n_bins: int = 10, tsne: bool = True, progress: bool = False, threads: int | None = 1) -> dict:
    """Every number of Table 1 and Fig. 4 from collected latents: MI, t-SNE sweeps, PCA, distance/force bins.

    Values are result objects (``TsneResult``, ``DistanceForceBins``) or dicts; ``results_json`` turns
    them into JSON. ``tsne=False`` skips t-SNE (the expensive part) and leaves ``"tsne"`` None.
    ``threads`` caps the BLAS and OpenMP threads meanwhile (None: no cap). One is the default: on a busy
    2-core machine, spinning threads made t-SNE and the SVD many times slower than one thread
    (docs/results/benchmarks), and for a few thousand points the parallel gain is small anyway.
    """
    if threads is not None:
        with threadpool_limits(limits=threads):
            out = latent_results(latents, force_summary_how, perplexities, tsne_rule, tsne_max_points, tsne_iter,
                                 seed, n_bins, tsne, progress, None)
        out["tsne_settings"]["threads"] = threads
        return out
    if force_summary_how not in FORCE_SUMMARIES:
        raise ValueError(f"unknown force summary {force_summary_how!r}; choose from {sorted(FORCE_SUMMARIES)}")
    if tsne_rule not in PERPLEXITY_RULES:
        raise ValueError(f"unknown perplexity rule {tsne_rule!r}; choose from {PERPLEXITY_RULES}")
    spaces = {"encoded": latents.encoded, "conditioned": latents.conditioned}
    force_values, force_name = force_summary(latents.force, force_summary_how)
    total_force, _ = force_summary(latents.force, "total")
    out = {
        "n_samples": len(latents),
        "force_summary": force_name,
        "force_label": FORCE_LABELS[force_summary_how],
        "force_values": force_values,
        "contact": total_force > CONTACT_THRESHOLD_N,
        "mi": mi_table(latents.encoded, latents.conditioned, latents.force, force_summary_how, seed),
        "pca": {s: pca_spectrum(z) for s, z in spaces.items()},
        "distance_force": {s: distance_force_bins(z, force_values, n_bins=n_bins) for s, z in spaces.items()},
        "tsne": None,
        "tsne_settings": {"rule": tsne_rule, "perplexities": [float(p) for p in perplexities],
                          "max_points": tsne_max_points, "iterations": tsne_iter or 1000, "seed": seed,
                          "threads": threads},
    }
    if tsne and len(latents) >= 4:
        total = n_tsne_runs(len(latents), perplexities, tsne_max_points) * len(spaces)
        with tqdm(total=total, desc="t-SNE sweep", unit="run", disable=not progress) as bar:
            out["tsne"] = {s: _tsne_sweep_steps(z, perplexities, tsne_rule, tsne_max_points, seed, tsne_iter, bar)
                           for s, z in spaces.items()}
    return out


# ----------------------------------------------------------------------------------------- Table 1


# ----------------------------------------------------------------------------------------- entry points


def analyze_latent(model, dm, split: str = "test", out_dir: str | Path | None = None, *, max_samples: int | None = 2000,
                   force_summary: str = "total", tsne_rule: str = "penalized",
                   perplexities: Sequence[float] = DEFAULT_PERPLEXITIES, tsne_max_points: int = 2000,
                   tsne_iter: int | None = None, seed: int = 0, n_bins: int = 10, tsne: bool = True,
                   threads: int | None = 1, batch_size: int = 256, ckpt_path: str | Path | None = None,
                   progress: bool = True) -> dict:
    """Table 1 and Fig. 4 numbers for ``model`` on the first ``max_samples`` of ``split`` (fixed order).

    Returns the dict written as ``latent.json`` (``mi_encoded``, ``mi_conditioned``, ``gain_percent`` at its
    top level). With ``out_dir`` the PNGs, ``latent.json``, ``table1.md`` and ``latents.npz`` are written
    there; without, nothing is written. ``tsne=False`` skips the t-SNE sweep (for quick MI numbers).
    """
    total = split_size(dm, split)
    total = max_samples if total is None else (total if max_samples is None else min(total, max_samples))
    batches = ordered_batches(dm, split, analysis_keys(model), norm=model_normalization(model),
                              batch_size=batch_size, max_samples=max_samples)
    with tqdm(total=total, desc=f"latents ({split})", unit="sample", disable=not progress) as bar:
        latents = collect_latents(model, batches, progress=bar)
    results = latent_results(latents, force_summary, perplexities, tsne_rule, tsne_max_points, tsne_iter, seed,
                             n_bins, tsne, progress, threads)
    hp = model.hparams
    summary = {
        "checkpoint": None if ckpt_path is None else str(ckpt_path),
        "data": str(getattr(dm, "root", "")) or None,
        "split": split,
        "hparams": {"inputs": list(hp.inputs), "outputs": list(hp.outputs), "latent_dim": int(hp.latent_dim)},
        **results_json(results),
    }
    if out_dir is not None:
        out = output_folder(out_dir)
        title = f"{modality_label(hp.inputs, hp.outputs)}, latent {hp.latent_dim}"
        files = {}
        for name, fig in latent_figures(results, title).items():
            files[name] = str(latent_plots.save(fig, out / FIGURE_FILES[name]))
        arrays = {"encoded": latents.encoded, "conditioned": latents.conditioned, "force": latents.force,
                  "episode": latents.episode, "step": latents.step}
        for space, result in (results["tsne"] or {}).items():
            arrays[f"tsne_{space}"], arrays[f"tsne_{space}_indices"] = result.embedding, result.indices
        with atomic_file(out / "latents.npz") as f:
            np.savez_compressed(f, **arrays)
        files.update(latents=str(out / "latents.npz"), json=str(out / "latent.json"), table1=str(out / "table1.md"))
        summary["files"] = files
        write_text(out / "latent.json", json.dumps(summary, indent=1, allow_nan=False))
        write_text(out / "table1.md", table1_markdown(summary))
    return summary


def default_out_dir(ckpt_path: Path) -> Path:
    """``<run>/analysis/latent``: ``<run>`` is the folder holding ``checkpoints/`` (else the checkpoint's)."""
    parent = ckpt_path.resolve().parent
    run = parent.parent if parent.name == "checkpoints" else parent
    return run / "analysis" / "latent"


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="vtp analyze latent",
        description="Mutual information, t-SNE and PCA of the encoded and conditioned latent spaces (Table 1, Fig. 4).",
    )
    p.add_argument("--ckpt_path", required=True, type=Path, help="a checkpoint written by `vtp fit`")
    p.add_argument("--data", type=Path, default=None, help="a `vtp data` folder (default: the one the model was trained on)")
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--out", type=Path, default=None, help="output folder (default: <run>/analysis/latent)")
    p.add_argument("--max_samples", type=integer(min=0), default=2000, help="the first N samples of the split (fixed order); 0: all")
    p.add_argument("--force_summary", default="total", choices=sorted(FORCE_SUMMARIES), help="force per sample: sum or max over links")
    p.add_argument("--tsne_rule", default="penalized", choices=PERPLEXITY_RULES,
                   help="perplexity choice: Cao & Wang's penalised KL, or the paper's lowest KL (drifts to the largest)")
    p.add_argument("--perplexities", type=number(gt=0), nargs="+", default=list(DEFAULT_PERPLEXITIES),
                   help="t-SNE perplexities to sweep (those >= the number of points are dropped)")
    p.add_argument("--tsne_max_points", type=integer(min=4), default=2000, help="seeded subsample embedded by t-SNE")
    p.add_argument("--tsne_iter", type=integer(min=250), default=None,
                   help="t-SNE iterations, >= 250 (default: sklearn's 1000)")
    p.add_argument("--threads", type=integer(min=0), default=1, help="BLAS/OpenMP threads of t-SNE, PCA, MI (0: no cap, all cores)")
    p.add_argument("--no_tsne", action="store_true", help="skip t-SNE: MI, PCA and Fig. 4C only")
    p.add_argument("--n_bins", type=integer(min=1), default=10, help="force bins of Fig. 4C")
    p.add_argument("--batch_size", type=integer(min=1), default=256)
    p.add_argument("--seed", type=integer(min=0), default=0)
    p.add_argument("--no_progress", action="store_true", help="no progress bars")
    return p


def _error(message: str) -> int:
    print(f"vtp analyze latent: error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.ckpt_path.is_file():
        return _error(f"checkpoint {args.ckpt_path} not found (fit writes them under runs/NAME/version_N/checkpoints/)")
    if args.data is not None and not (args.data / DATASET_MANIFEST).is_file():
        return _error(f"{args.data} is not a `vtp data` folder (no dataset.json)")
    if args.max_samples < 0 or args.tsne_max_points < 4 or args.n_bins < 1:
        return _error("--max_samples must be >= 0, --tsne_max_points >= 4 and --n_bins >= 1")
    if any(p <= 0 for p in args.perplexities):
        return _error("perplexities must be > 0")
    from vtp.analysis.loading import load_datamodule
    from vtp.inference.loading import load_model
    from vtp.model.checkpoint import read_checkpoint

    try:
        checkpoint = read_checkpoint(args.ckpt_path)
        model = load_model(args.ckpt_path, checkpoint)
        dm = load_datamodule(args.ckpt_path, args.data, batch_size=args.batch_size, checkpoint=checkpoint)
    except (FileNotFoundError, ValueError) as err:
        return _error(str(err))
    if args.split not in dm.manifest["splits"] or dm.samples(args.split) == 0:
        return _error(f"{dm.root} has no {args.split} samples")
    out = args.out or default_out_dir(args.ckpt_path)
    summary = analyze_latent(
        model, dm, args.split, out, max_samples=args.max_samples or None, force_summary=args.force_summary,
        tsne_rule=args.tsne_rule, perplexities=args.perplexities, tsne_max_points=args.tsne_max_points,
        tsne_iter=args.tsne_iter, threads=args.threads or None, seed=args.seed, n_bins=args.n_bins,
        tsne=not args.no_tsne, batch_size=args.batch_size, ckpt_path=args.ckpt_path, progress=not args.no_progress,
    )
    print(table1_markdown(summary))
    print(f"wrote {out}")
    return 0
