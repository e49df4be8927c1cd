"""Latent-space analysis of the encoded and conditioned spaces (paper: Table 1 and Fig. 4).

Plain numpy / scikit-learn on arrays: latent codes ``[N, D]`` and the matching per-sample force
(``[N, links]`` in N, or already summarised ``[N]``). Every result converts to JSON with ``to_dict()``
or already is a dict of python floats and lists (NaN becomes ``None``).

- Table 1: mutual information between each sample's distance from its distribution's centroid and the
  applied force, for the encoded space, and for the conditioned one as an information gain in percent.
- Fig. 4A/B: t-SNE embeddings, with the perplexity chosen by a sweep (two rules, the one that ran is
  recorded); PCA spectra as the linear view.
- Fig. 4C: binned distance-from-centroid versus force.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np
from sklearn.decomposition import PCA
from sklearn.feature_selection import mutual_info_regression
from sklearn.manifold import TSNE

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


def select_perplexity(records: Sequence[Sequence[float]], rule: str, n: int) -> float:
    """Perplexity chosen from a recorded sweep of ``(perplexity, kl_divergence, ...)`` rows.

    ``"min_kl"`` is the paper's rule (lowest KL). t-SNE's KL falls as perplexity grows, so it drifts to
    the largest perplexity tried (the paper landed on 1000). ``"penalized"`` minimises Cao & Wang's S,
    recomputed from KL and ``n`` (the number of points embedded), which charges for large perplexities.
    Ties go to the first row.
    """
    if rule not in PERPLEXITY_RULES:
        raise ValueError(f"unknown perplexity rule {rule!r}; choose from {PERPLEXITY_RULES}")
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


def tsne_sweep(
    latents,
    perplexities: Sequence[float] = DEFAULT_PERPLEXITIES,
    rule: str = "penalized",
    max_points: int = 2000,
    seed: int = 0,
    n_iter: int | None = None,
) -> TsneResult:
    """Run t-SNE once per perplexity on a seeded subsample and keep the run ``rule`` selects.

    Perplexities at or above the number of points are dropped (sklearn needs perplexity < n); if none
    remains, ``(n - 1) / 3`` runs alone (the largest for which every point still has 3 * perplexity
    neighbours) and ``fallback_perplexity`` says so. ``n_iter`` is the optimisation length (sklearn's
    default, 1000, when None; at least 250).
    """
    if rule not in PERPLEXITY_RULES:
        raise ValueError(f"unknown perplexity rule {rule!r}; choose from {PERPLEXITY_RULES}")
    latents = _as_2d(latents)
    indices = subsample_indices(len(latents), max_points, seed)
    points = latents[indices]
    n = len(points)
    if n < 4:
        raise ValueError(f"t-SNE needs at least 4 points, got {n}")
    requested = sorted({float(p) for p in perplexities})
    valid = [p for p in requested if p < n]
    dropped = [p for p in requested if p >= n]
    fallback = not valid
    if fallback:
        valid = [(n - 1) / 3.0]
    iter_kwargs = {} if n_iter is None else {_TSNE_ITER_KWARG: n_iter}

    records, embeddings = [], {}
    for perplexity in valid:
        tsne = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed, **iter_kwargs)
        embeddings[perplexity] = tsne.fit_transform(points)
        kl = float(tsne.kl_divergence_)
        records.append(SweepRecord(perplexity, kl, penalized_criterion(kl, perplexity, n)))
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
