"""Figures of the latent-space analysis (paper Fig. 4), from the results of ``vtp.analysis.latent``.

Figures are built with ``matplotlib.figure.Figure`` rather than pyplot: no global backend or figure
registry is touched, PNGs render through Agg, and the caller decides where a figure goes (a file through
``vtp.core.files.save_figure``, TensorBoard's ``add_figure``). Inputs may be result objects or their ``to_dict()``
form read back from JSON.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

if TYPE_CHECKING:
    from vtp.analysis.latent import TsneResult

SPACE_LABELS = ("encoded", "conditioned")


def _as_dict(result) -> dict:
    return result.to_dict() if hasattr(result, "to_dict") else dict(result)


def _floats(values) -> np.ndarray:
    """JSON lists (None for NaN) back to a float array."""
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def _tsne_panel(ax, embedding, force, norm: Normalize, title: str, size: float):
    """A t-SNE embedding on ``ax``, coloured by force (high forces drawn last, on top); returns the points."""
    embedding, force = np.asarray(embedding, float), np.asarray(force, float)
    order = np.argsort(force)
    points = ax.scatter(*embedding[order].T, c=force[order], s=size, cmap="viridis", norm=norm, linewidths=0)
    ax.set(title=title, xticks=[], yticks=[], aspect="equal")
    return points


def tsne_scatter(
    embedding_enc,
    force_enc,
    embedding_cond,
    force_cond,
    title: str | None = None,
    force_label: str = "total force [N]",
) -> Figure:
    """Fig. 4A/B: encoded beside conditioned t-SNE embedding, coloured by force on one shared scale."""
    force_enc, force_cond = np.asarray(force_enc, float), np.asarray(force_cond, float)
    norm = Normalize(min(force_enc.min(), force_cond.min()), max(force_enc.max(), force_cond.max()))
    fig = Figure(figsize=(10, 4.5), layout="constrained")
    axes = fig.subplots(1, 2)
    panels = zip(axes, (embedding_enc, embedding_cond), (force_enc, force_cond), SPACE_LABELS)
    for ax, embedding, force, label in panels:
        points = _tsne_panel(ax, embedding, force, norm, f"{label} latent space", size=4)
    fig.colorbar(points, ax=axes, label=force_label, shrink=0.9)
    if title:
        fig.suptitle(title)
    return fig


def pca_spectrum_plot(spectra: Mapping[str, Mapping]) -> Figure:
    """Explained variance ratio per component and cumulative, one line per named spectrum."""
    fig = Figure(figsize=(10, 4), layout="constrained")
    ax_ratio, ax_cumulative = fig.subplots(1, 2)
    for name, spectrum in spectra.items():
        ratio, cumulative = spectrum["explained_variance_ratio"], spectrum["cumulative_ratio"]
        components = np.arange(1, len(ratio) + 1)
        ax_ratio.plot(components, ratio, marker=".", label=name)
        ax_cumulative.plot(components, cumulative, marker=".", label=name)
    ax_ratio.set(xlabel="principal component", ylabel="explained variance ratio", yscale="log")
    ax_cumulative.set(xlabel="principal components", ylabel="cumulative explained variance", ylim=(0, 1.02))
    ax_cumulative.legend()
    return fig


def distance_force_plot(bins_enc, bins_cond, force_label: str = "total force [N]") -> Figure:
    """Fig. 4C: mean ± std of the normalised distance from the centroid per force bin, both spaces."""
    fig = Figure(figsize=(5.5, 4), layout="constrained")
    ax = fig.subplots()
    for bins, label in zip((bins_enc, bins_cond), SPACE_LABELS):
        bins = _as_dict(bins)
        centers, mean, std = _floats(bins["centers"]), _floats(bins["mean"]), _floats(bins["std"])
        line, = ax.plot(centers, mean, marker="o", label=label)
        ax.fill_between(centers, mean - std, mean + std, color=line.get_color(), alpha=0.25, linewidth=0)
    ax.set(xlabel=force_label, ylabel=f"distance from centroid / its {bins['normalisation']}")
    ax.legend()
    return fig


def tsne_sweep_plot(records: Sequence[Sequence[float]], chosen: float | None = None) -> Figure:
    """KL divergence and Cao & Wang's S against perplexity, the chosen perplexity marked.

    ``records`` are ``(perplexity, kl_divergence, criterion)`` rows (``TsneResult.records``) or their
    dict form; without ``chosen`` the minimum of S (the penalised rule) is marked.
    """
    keys = ("perplexity", "kl_divergence", "criterion")
    rows = [tuple(r[k] for k in keys) if isinstance(r, Mapping) else tuple(r[:3]) for r in records]
    perplexity, kl, criterion = (np.array(column, float) for column in zip(*rows))
    if chosen is None:
        chosen = perplexity[int(np.argmin(criterion))]
    fig = Figure(figsize=(5.5, 4), layout="constrained")
    ax_kl = fig.subplots()
    ax_s = ax_kl.twinx()
    ax_kl.plot(perplexity, kl, marker="o", color="C0", label="KL divergence")
    ax_s.plot(perplexity, criterion, marker="s", color="C1", label="S = 2 KL + log(n) Perp / n")
    ax_kl.axvline(chosen, color="grey", linestyle="--", label=f"chosen: {chosen:g}")
    ax_kl.set(xlabel="perplexity", ylabel="KL divergence", xscale="log")
    ax_kl.set_xticks(perplexity, [f"{p:g}" for p in perplexity], minor=False)
    ax_kl.xaxis.set_minor_locator(NullLocator())
    ax_s.set_ylabel("S (Cao & Wang 2017)")
    handles = [h for ax in (ax_kl, ax_s) for h in ax.get_legend_handles_labels()[0]]
    fig.legend(handles=handles, loc="outside upper center", ncols=3, fontsize="small")
    return fig


def tsne_single(embedding, force, norm: Normalize, title: str, force_label: str) -> Figure:
    """One panel of Fig. 4A or 4B: a t-SNE embedding coloured by force."""
    fig = Figure(figsize=(5.5, 4.5), layout="constrained")
    ax = fig.subplots()
    points = _tsne_panel(ax, embedding, force, norm, title, size=5)
    fig.colorbar(points, ax=ax, label=force_label, shrink=0.9)
    return fig


def tsne_sweeps_plot(sweeps: dict[str, TsneResult]) -> Figure:
    """KL divergence and Cao & Wang's S against perplexity for both spaces; the chosen perplexities dashed."""
    fig = Figure(figsize=(10, 4), layout="constrained")
    ax_kl, ax_s = fig.subplots(1, 2)
    for i, (space, result) in enumerate(sweeps.items()):
        perplexity = [r.perplexity for r in result.records]
        color = f"C{i}"
        ax_kl.plot(perplexity, [r.kl_divergence for r in result.records], marker="o", color=color, label=space)
        ax_s.plot(perplexity, [r.criterion for r in result.records], marker="s", color=color, label=space)
        for ax in (ax_kl, ax_s):
            ax.axvline(result.perplexity, color=color, linestyle="--", alpha=0.6)
    rule = next(iter(sweeps.values())).rule
    ax_kl.set(xlabel="perplexity", ylabel="KL divergence", xscale="log", title="t-SNE KL (the paper's rule: min)")
    ax_s.set(xlabel="perplexity", ylabel="S = 2 KL + log(n) Perp / n", xscale="log", title="Cao & Wang (2017) S")
    ax_kl.legend(title=f"dashed: chosen ({rule})", fontsize="small")
    return fig


def latent_figures(results: dict, title: str | None = None) -> dict[str, Figure]:
    """Fig. 4 A+B (and each alone), C, the PCA spectra and the t-SNE sweep, keyed like ``FIGURE_FILES``."""
    label, force = results["force_label"], np.asarray(results["force_values"], float)
    figures = {
        "fig4c_distance_force": distance_force_plot(
            results["distance_force"]["encoded"], results["distance_force"]["conditioned"], force_label=label),
        "pca_spectrum": pca_spectrum_plot(results["pca"]),
    }
    tsne = results["tsne"]
    if tsne is not None:
        enc, cond = tsne["encoded"], tsne["conditioned"]
        f_enc, f_cond = force[enc.indices], force[cond.indices]
        suffix = f" (perplexity {enc.perplexity:g} / {cond.perplexity:g}, {enc.rule})"
        figures["fig4_tsne"] = tsne_scatter(enc.embedding, f_enc, cond.embedding, f_cond,
                                                         title=(title or "t-SNE") + suffix, force_label=label)
        norm = Normalize(min(f_enc.min(), f_cond.min()), max(f_enc.max(), f_cond.max()))
        figures["fig4a_encoded_tsne"] = tsne_single(
            enc.embedding, f_enc, norm, f"(A) encoded latent space, perplexity {enc.perplexity:g}", label)
        figures["fig4b_conditioned_tsne"] = tsne_single(
            cond.embedding, f_cond, norm, f"(B) conditioned latent space, perplexity {cond.perplexity:g}", label)
        figures["tsne_sweep"] = tsne_sweeps_plot(tsne)
    return figures
