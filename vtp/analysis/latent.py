"""Latent-space analysis of the encoded and conditioned spaces (paper: Table 1 and Fig. 4), and `vtp analyze latent`.

The numbers are plain numpy / scikit-learn on arrays: latent codes ``[N, D]`` and the matching per-sample force
(``[N, links]`` in N, or already summarised ``[N]``). Every result converts to JSON with ``to_dict()`` or already
is a dict of python floats and lists (NaN becomes ``None``).

- Table 1: mutual information between each sample's distance from its distribution's centroid and the
  applied force, for the encoded space, and for the conditioned one as an information gain in percent.
- Fig. 4A/B: t-SNE embeddings, with the perplexity chosen by a sweep (two rules, the one that ran is
  recorded); PCA spectra as the linear view.
- Fig. 4C: binned distance-from-centroid versus force.

``latent_results`` computes them all from collected latents (``vtp.analysis.loading``: ``ordered_batches``, a
split in its fixed shard order, and ``collect_latents``, the mean latents under no_grad, shared with
``vtp.training.callbacks.LatentSpaceMonitor`` and the sweep's MI); their figures are
``vtp.analysis.latent_plots.latent_figures``. ``analyze_checkpoint`` is `vtp analyze latent`: for one checkpoint
it writes to its output folder (default ``<run>/analysis/latent``, ``<run>`` being the folder above
``checkpoints/``):

- ``fig4_tsne.png`` (A and B side by side), ``fig4a_encoded_tsne.png``, ``fig4b_conditioned_tsne.png``,
  ``fig4c_distance_force.png``, ``pca_spectrum.png``, ``tsne_sweep.png``;
- ``latent.json``: MI per space and the gain, the t-SNE sweeps with the perplexity and rule that ran, PCA
  spectra, the binned distance/force statistics, the checkpoint and the model's modalities;
- ``table1.md``: this model's cells of Table 1 (encoded MI, conditioned as a gain in percent);
- ``latents.npz``: the latents, forces, episode/step ids and t-SNE embeddings, for re-plotting.
"""

from __future__ import annotations

import inspect
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from sklearn.decomposition import PCA
from sklearn.feature_selection import mutual_info_regression
from sklearn.manifold import TSNE
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from vtp.analysis.latent_plots import latent_figures
from vtp.analysis.loading import (
    PHYSICAL_KEYS,
    InputError,
    Latents,
    analysis_folder,
    analysis_keys,
    collect_latents,
    load_datamodule,
    model_normalization,
    ordered_batches,
    split_size,
)
from vtp.core.cases import modality_label
from vtp.core.filenames import DATASET_MANIFEST
from vtp.core.files import atomic_file, output_folder, save_figure, write_text
from vtp.core.schema import CONTACT_THRESHOLD_N
from vtp.inference.loading import load_model
from vtp.model.checkpoint import read_checkpoint

FORCE_SUMMARIES = {"total": ("total_force_N", np.sum), "max": ("max_force_N", np.max)}
PERPLEXITY_RULES = ("penalized", "min_kl")
DEFAULT_PERPLEXITIES = (5, 15, 30, 50, 100, 200, 500, 1000)
MI_EPS = 1e-12  # an encoded MI at or below this gives no finite gain
# sklearn renamed TSNE's n_iter to max_iter in 1.5 (and dropped n_iter in 1.7); the project allows >= 1.4
_TSNE_ITER_KWARG = "max_iter" if "max_iter" in inspect.signature(TSNE).parameters else "n_iter"


def jsonable(value):
    """Tensors, arrays and numpy scalars to python lists and floats; NaN/inf to None; recursively.

    Tensors are recognised by their ``detach`` method, so that this module needs no torch.
    """
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.integer, np.bool_)):
        return value.item()
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _as_2d(latents) -> np.ndarray:
    latents = np.asarray(latents, dtype=np.float64)
    if latents.ndim != 2:
        raise ValueError(f"latents must be [N, D], got shape {latents.shape}")
    return latents


def _check_same_length(latents: np.ndarray, values: np.ndarray) -> None:
    if values.ndim != 1 or len(values) != len(latents):
        raise ValueError(f"expected force values of shape [{len(latents)}], got {values.shape}")


# ----------------------------------------------------------------------------------------- force, MI


def force_summary(force, how: str = "total") -> tuple[np.ndarray, str]:
    """Per-sample force: total or max over links of ``[N, links]``; ``[N]`` passes through unchanged."""
    if how not in FORCE_SUMMARIES:
        raise ValueError(f"unknown force summary {how!r}; choose from {sorted(FORCE_SUMMARIES)}")
    name, reduce = FORCE_SUMMARIES[how]
    force = np.asarray(force, dtype=np.float64)
    if force.ndim == 1:
        return force, name
    if force.ndim != 2:
        raise ValueError(f"force must be [N, links] or [N], got shape {force.shape}")
    return reduce(force, axis=1), name


def centroid_distance(latents) -> np.ndarray:
    """Euclidean distance of each sample from the mean of all samples, ``[N]``."""
    latents = _as_2d(latents)
    return np.linalg.norm(latents - latents.mean(axis=0), axis=1)


def distance_force_mi(latents, force_values, seed: int = 0, n_neighbors: int = 3) -> float:
    """Mutual information (nats, k-NN estimator) between distance-from-centroid and force."""
    latents, force_values = _as_2d(latents), np.asarray(force_values, dtype=np.float64)
    _check_same_length(latents, force_values)
    distance = centroid_distance(latents)[:, None]
    mi = mutual_info_regression(distance, force_values, n_neighbors=n_neighbors, random_state=seed)
    return float(mi[0])


def mi_table(encoded, conditioned, force, how: str = "total", seed: int = 0) -> dict:
    """One cell pair of Table 1: encoded MI, conditioned MI and the gain between them.

    ``gain_percent = 100 * (mi_conditioned - mi_encoded) / mi_encoded``; it is ``None`` (JSON null)
    when ``mi_encoded <= 1e-12``: the estimator clips MI at zero, and no finite gain exists then.
    """
    force_values, name = force_summary(force, how)
    mi_encoded = distance_force_mi(encoded, force_values, seed=seed)
    mi_conditioned = distance_force_mi(conditioned, force_values, seed=seed)
    gain = 100.0 * (mi_conditioned - mi_encoded) / mi_encoded if mi_encoded > MI_EPS else None
    return {
        "force_summary": name,
        "mi_encoded": mi_encoded,
        "mi_conditioned": mi_conditioned,
        "gain_percent": gain,
        "n_samples": int(len(force_values)),
    }


# ----------------------------------------------------------------------------------------- t-SNE


class SweepRecord(NamedTuple):
    perplexity: float
    kl_divergence: float
    criterion: float  # Cao & Wang's S; recorded whichever rule chose


def penalized_criterion(kl_divergence: float, perplexity: float, n: int) -> float:
    """Cao & Wang (2017), "Automatic selection of t-SNE perplexity": S = 2 KL + log(n) * Perp / n."""
    return 2.0 * kl_divergence + math.log(n) * perplexity / n


def check_rule(rule: str) -> None:
    """Raise ValueError unless ``rule`` is one of ``PERPLEXITY_RULES``."""
    if rule not in PERPLEXITY_RULES:
        raise ValueError(f"unknown perplexity rule {rule!r}; choose from {PERPLEXITY_RULES}")


def select_perplexity(records: Sequence[Sequence[float]], rule: str, n: int) -> float:
    """Perplexity chosen from a recorded sweep of ``(perplexity, kl_divergence, ...)`` rows.

    ``"min_kl"`` is the paper's rule (lowest KL). t-SNE's KL falls as perplexity grows, so it drifts to
    the largest perplexity tried (the paper landed on 1000). ``"penalized"`` minimises Cao & Wang's S,
    recomputed from KL and ``n`` (the number of points embedded), which charges for large perplexities.
    Ties go to the first row.
    """
    check_rule(rule)
    if not records:
        raise ValueError("empty perplexity sweep")
    perplexities = [float(r[0]) for r in records]
    if rule == "min_kl":
        scores = [float(r[1]) for r in records]
    else:
        scores = [penalized_criterion(float(r[1]), p, n) for r, p in zip(records, perplexities)]
    return perplexities[int(np.argmin(scores))]


@dataclass
class TsneResult:
    perplexity: float  # the chosen one
    rule: str
    embedding: np.ndarray  # [n_points, 2], the chosen run, rows match `indices`
    indices: np.ndarray  # rows of the input latents that were embedded
    records: list[SweepRecord]
    n_points: int
    dropped_perplexities: list[float] = field(default_factory=list)  # >= n_points: sklearn refuses them
    fallback_perplexity: bool = False  # True: none requested was valid, (n - 1) / 3 ran instead

    def to_dict(self) -> dict:
        out = asdict(self)
        out["records"] = [r._asdict() for r in self.records]
        return jsonable(out)


def subsample_indices(n: int, max_points: int, seed: int = 0) -> np.ndarray:
    """Sorted, seeded subset of ``range(n)`` of size ``min(n, max_points)``."""
    if n <= max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=max_points, replace=False))


def sweep_perplexities(perplexities: Sequence[float], n: int) -> tuple[list[float], list[float], bool]:
    """The perplexities a sweep over ``n`` points runs, those it drops, and whether it falls back.

    Perplexities at or above ``n`` are dropped (sklearn needs perplexity < n); if none remains, ``(n - 1) / 3``
    runs alone (the largest for which every point still has 3 * perplexity neighbours).

    Returns:
        (the perplexities run, ascending; those dropped; True where the fallback runs).
    """
    requested = sorted({float(p) for p in perplexities})
    valid = [p for p in requested if p < n]
    dropped = [p for p in requested if p >= n]
    return (valid, dropped, False) if valid else ([(n - 1) / 3.0], dropped, True)


def tsne_sweep(
    latents,
    perplexities: Sequence[float] = DEFAULT_PERPLEXITIES,
    rule: str = "penalized",
    max_points: int = 2000,
    seed: int = 0,
    n_iter: int | None = None,
    on_run: Callable[[float], None] | None = None,
) -> TsneResult:
    """Run t-SNE once per perplexity on a seeded subsample and keep the run ``rule`` selects.

    The perplexities run are ``sweep_perplexities``' (``fallback_perplexity`` says where none requested was
    valid). ``n_iter`` is the optimisation length (sklearn's default, 1000, when None; at least 250).
    ``on_run(perplexity)`` is called after each run (a progress bar's update).
    """
    check_rule(rule)
    latents = _as_2d(latents)
    indices = subsample_indices(len(latents), max_points, seed)
    points = latents[indices]
    n = len(points)
    if n < 4:
        raise ValueError(f"t-SNE needs at least 4 points, got {n}")
    valid, dropped, fallback = sweep_perplexities(perplexities, n)
    iter_kwargs = {} if n_iter is None else {_TSNE_ITER_KWARG: n_iter}

    records, embeddings = [], {}
    for perplexity in valid:
        tsne = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed, **iter_kwargs)
        embeddings[perplexity] = tsne.fit_transform(points)
        kl = float(tsne.kl_divergence_)
        records.append(SweepRecord(perplexity, kl, penalized_criterion(kl, perplexity, n)))
        if on_run is not None:
            on_run(perplexity)
    chosen = select_perplexity(records, rule, n)
    return TsneResult(chosen, rule, embeddings[chosen], indices, records, n, dropped, fallback)


# ----------------------------------------------------------------------------------------- PCA


def pca_spectrum(latents, n_components: int | None = None) -> dict:
    """Explained variance ratio per principal component (descending) and its cumulative sum."""
    pca = PCA(n_components=n_components, svd_solver="full").fit(_as_2d(latents))
    ratio = pca.explained_variance_ratio_
    return {
        "n_components": int(pca.n_components_),
        "explained_variance": pca.explained_variance_.tolist(),
        "explained_variance_ratio": ratio.tolist(),
        "cumulative_ratio": np.cumsum(ratio).tolist(),
    }


def pca_projection(latents, n_components: int = 2) -> np.ndarray:
    """Latents projected on their first principal components, ``[N, n_components]``."""
    return PCA(n_components=n_components, svd_solver="full").fit_transform(_as_2d(latents))


# ----------------------------------------------------------------------------------------- Fig. 4C


@dataclass
class DistanceForceBins:
    edges: np.ndarray  # [n_bins + 1] force bin edges, last bin closed on the right
    centers: np.ndarray  # [n_bins]
    count: np.ndarray  # [n_bins]
    mean: np.ndarray  # [n_bins] mean normalised distance, NaN in empty bins
    std: np.ndarray  # [n_bins] population std, NaN in empty bins
    binning: str  # "uniform" or "quantile"
    normalisation: str  # the distance was divided by its "mean" or "max" over all samples
    distance_scale: float  # the divisor itself, in latent units

    def to_dict(self) -> dict:
        return jsonable(asdict(self))


def _force_edges(force_values: np.ndarray, n_bins: int, binning: str) -> np.ndarray:
    if binning == "uniform":
        edges = np.linspace(force_values.min(), force_values.max(), n_bins + 1)
    elif binning == "quantile":
        edges = np.quantile(force_values, np.linspace(0.0, 1.0, n_bins + 1))
    else:
        raise ValueError(f"unknown binning {binning!r}; choose 'uniform' or 'quantile'")
    edges = np.unique(edges)  # ties (many samples without contact) merge quantile bins
    return edges if len(edges) > 1 else np.repeat(edges, 2)  # constant force: one bin


def distance_force_bins(
    latents, force_values, n_bins: int = 10, binning: str = "uniform", normalise: str = "mean"
) -> DistanceForceBins:
    """Binned normalised distance-from-centroid versus force (Fig. 4C).

    The distance is divided by its mean (default) or max over all samples, so that spaces of different
    dimension and scale share one axis. Quantile bins may come out fewer than ``n_bins`` when force
    values tie; ``len(count)`` is the number that ran.
    """
    latents, force_values = _as_2d(latents), np.asarray(force_values, dtype=np.float64)
    _check_same_length(latents, force_values)
    if normalise not in ("mean", "max"):
        raise ValueError(f"unknown normalisation {normalise!r}; choose 'mean' or 'max'")
    distance = centroid_distance(latents)
    scale = float(distance.mean() if normalise == "mean" else distance.max())
    distance = distance / scale if scale > 0 else distance
    edges = _force_edges(force_values, n_bins, binning)
    n_actual = len(edges) - 1
    which = np.clip(np.searchsorted(edges, force_values, side="right") - 1, 0, n_actual - 1)
    count = np.bincount(which, minlength=n_actual)
    mean = np.full(n_actual, np.nan)
    std = np.full(n_actual, np.nan)
    for b in np.flatnonzero(count):
        mean[b], std[b] = distance[which == b].mean(), distance[which == b].std()
    centers = 0.5 * (edges[:-1] + edges[1:])
    return DistanceForceBins(edges, centers, count, mean, std, binning, normalise, scale)


# ----------------------------------------------------------------------------------------- the report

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


def latent_results(latents: Latents, force_summary_how: str = "total",
                   perplexities: Sequence[float] = DEFAULT_PERPLEXITIES, tsne_rule: str = "penalized",
                   tsne_max_points: int = 2000, tsne_iter: int | None = None, seed: int = 0, n_bins: int = 10,
                   tsne: bool = True, progress: bool = False, threads: int | None = 1) -> dict:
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
    check_rule(tsne_rule)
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
        runs = len(sweep_perplexities(perplexities, min(len(latents), tsne_max_points))[0])
        with tqdm(total=runs * len(spaces), desc="t-SNE sweep", unit="run", disable=not progress) as bar:
            out["tsne"] = {s: tsne_sweep(z, perplexities, tsne_rule, tsne_max_points, seed, tsne_iter,
                                         on_run=lambda _: bar.update(1))
                           for s, z in spaces.items()}
    return out


def results_json(results: dict) -> dict:
    """The JSON part of ``latent_results`` (t-SNE embeddings and per-sample arrays left out)."""
    tsne = None
    if results["tsne"] is not None:
        tsne = {s: {k: v for k, v in r.to_dict().items() if k not in ("embedding", "indices")}
                for s, r in results["tsne"].items()}
    contact = np.asarray(results["contact"])
    return jsonable({
        "n_samples": results["n_samples"],
        "force_summary": results["force_summary"],
        "mi": results["mi"],
        "mi_encoded": results["mi"]["mi_encoded"],
        "mi_conditioned": results["mi"]["mi_conditioned"],
        "gain_percent": results["mi"]["gain_percent"],
        "force": {"mean": float(np.mean(results["force_values"])), "max": float(np.max(results["force_values"])),
                  "contact_fraction": float(contact.mean()), "contact_threshold_N": CONTACT_THRESHOLD_N},
        "tsne_settings": results["tsne_settings"],
        "tsne": tsne,
        "chosen_perplexity": None if tsne is None else {s: r["perplexity"] for s, r in tsne.items()},
        "pca": results["pca"],
        "distance_force": {s: b.to_dict() for s, b in results["distance_force"].items()},
    })


def format_gain(mi: dict) -> str:
    """The conditioned space's cell of Table 1: its gain over the encoded MI, or, where the encoded MI is 0 (the
    estimator clips it there) and a gain relative to it is undefined, the conditioned MI itself and why."""
    if mi["gain_percent"] is None:
        return f"undefined: encoded MI 0, conditioned MI {mi['mi_conditioned']:.2f}"
    return f"{mi['gain_percent']:+.0f}%"


def table1_markdown(summary: dict) -> str:
    """This model's two cells of Table 1: encoded MI (nats) and the conditioned space as a gain in percent."""
    hp = summary.get("hparams") or {}
    dim = hp.get("latent_dim", "?")
    label = modality_label(hp.get("inputs", []), hp.get("outputs", []))
    mi = summary["mi"]
    return "\n".join([
        f"Mutual information (nats) between the distance from the latent centroid and the {summary['force_summary']}"
        f" ({summary.get('split', '?')} split, {summary['n_samples']} samples); the conditioned space as the gain"
        " over the encoded one.",
        "",
        f"| input modalities | latent space dimension {dim} | latent space |",
        "| --- | --- | --- |",
        f"| {label} | {mi['mi_encoded']:.2f} | encoded |",
        f"|  | {format_gain(mi)} | conditioned |",
        "",
        f"mi_conditioned = {mi['mi_conditioned']:.4f}, mi_encoded = {mi['mi_encoded']:.4f}"
        + (f"; checkpoint: {summary['checkpoint']}" if summary.get("checkpoint") else ""),
        "",
    ])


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
                              batch_size=batch_size, max_samples=max_samples, stored=PHYSICAL_KEYS)
    with tqdm(total=total, desc=f"latents ({split})", unit="sample", disable=not progress) as bar:
        latents = collect_latents(model, batches, progress=bar)
    results = latent_results(latents, force_summary, perplexities, tsne_rule, tsne_max_points, tsne_iter, seed,
                             n_bins, tsne, progress, threads)
    hp = model.network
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
            files[name] = str(save_figure(fig, out / FIGURE_FILES[name]))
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
    """``<run>/analysis/latent`` (``vtp.analysis.loading.analysis_folder``)."""
    return analysis_folder(ckpt_path, "latent")


def analyze_checkpoint(ckpt_path: Path, data: Path | None = None, split: str = "test", out_dir: Path | None = None, *,
                       batch_size: int = 256, **settings) -> dict:
    """`vtp analyze latent`: ``analyze_latent`` for a checkpoint, on its own data (or the folder ``data``).

    Args:
        ckpt_path: a checkpoint written by `vtp fit`.
        data: a `vtp data` folder; None: the one the model was trained on.
        split: train, val or test.
        out_dir: where the figures, JSON, table and arrays go; None: ``default_out_dir(ckpt_path)``.
        batch_size: samples per forward pass.
        **settings: the other keyword arguments of ``analyze_latent``.

    Returns:
        ``analyze_latent``'s summary, with the folder it wrote as ``"out"``.

    Raises:
        InputError: a checkpoint, data folder or split the analysis cannot use, in one line.
    """
    if not ckpt_path.is_file():
        raise InputError(f"checkpoint {ckpt_path} not found (fit writes them under runs/NAME/version_N/checkpoints/)")
    if data is not None and not (data / DATASET_MANIFEST).is_file():
        raise InputError(f"{data} is not a `vtp data` folder (no dataset.json)")
    try:
        checkpoint = read_checkpoint(ckpt_path)
        model = load_model(ckpt_path, checkpoint)
        dm = load_datamodule(ckpt_path, data, batch_size=batch_size, checkpoint=checkpoint)
    except (FileNotFoundError, ValueError) as err:
        raise InputError(str(err)) from err
    if split not in dm.manifest["splits"] or dm.samples(split) == 0:
        raise InputError(f"{dm.root} has no {split} samples")
    out = out_dir or default_out_dir(ckpt_path)
    summary = analyze_latent(model, dm, split, out, batch_size=batch_size, ckpt_path=ckpt_path, **settings)
    return {**summary, "out": str(out)}
