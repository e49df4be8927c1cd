"""Latent-space analysis on synthetic latents with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vtp.analysis import latent_plots
from vtp.analysis.latent import (
    SweepRecord,
    centroid_distance,
    distance_force_bins,
    distance_force_mi,
    force_summary,
    mi_table,
    pca_projection,
    pca_spectrum,
    penalized_criterion,
    select_perplexity,
    sweep_perplexities,
    tsne_sweep,
)
from vtp.core.files import save_figure

FAST_TSNE = dict(n_iter=250)


def random_directions(rng, n, dim):
    u = rng.normal(size=(n, dim))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def symmetric_shell(rng, force, dim=6):
    """Latents whose distance from their centroid is exactly ``force``: every point has its mirror."""
    points = random_directions(rng, len(force), dim) * force[:, None]
    return np.concatenate([points, -points]), np.concatenate([force, force])


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def assert_json(result: dict) -> None:
    json.dumps(result, allow_nan=False)


# ----------------------------------------------------------------------------------------- force, MI


def test_force_summary_total_max_and_passthrough():
    force = np.array([[1.0, 2.0, 3.0], [0.0, 0.5, 0.0]])
    total, name = force_summary(force, "total")
    assert name == "total_force_N" and total.tolist() == [6.0, 0.5]
    peak, name = force_summary(force, "max")
    assert name == "max_force_N" and peak.tolist() == [3.0, 0.5]
    values, _ = force_summary(np.array([1.0, 2.0]), "max")
    assert values.tolist() == [1.0, 2.0]
    with pytest.raises(ValueError, match="unknown force summary"):
        force_summary(force, "mean")


def test_centroid_distance_is_distance_from_mean():
    latents = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 3.0], [1.0, -3.0]])  # mean (1, 0)
    np.testing.assert_allclose(centroid_distance(latents), [1.0, 1.0, 3.0, 3.0])


def test_mi_near_zero_for_independent_force(rng):
    latents, force = rng.normal(size=(1000, 8)), rng.uniform(0, 10, 1000)
    assert distance_force_mi(latents, force) < 0.05


def test_mi_high_for_force_determined_by_distance(rng):
    latents = rng.normal(size=(1000, 8))
    force = np.sqrt(centroid_distance(latents)) * 3.0
    assert distance_force_mi(latents, force) > 1.0


def test_mi_same_seed_same_value(rng):
    latents = rng.normal(size=(300, 4))
    force = centroid_distance(latents) + rng.normal(scale=0.5, size=300)
    assert distance_force_mi(latents, force, seed=3) == distance_force_mi(latents, force, seed=3)


def test_mi_rejects_mismatched_force(rng):
    with pytest.raises(ValueError):
        distance_force_mi(rng.normal(size=(10, 3)), np.ones(9))


def test_mi_table_gain_positive_when_conditioned_encodes_force_by_radius(rng):
    n, dim = 1000, 8
    per_link = rng.uniform(0, 0.5, size=(n, 20))
    total, _ = force_summary(per_link)
    encoded = rng.normal(size=(n, dim))
    encoded[:, 0] += 0.05 * total  # weak signal buried in noise
    conditioned = random_directions(rng, n, dim) * total[:, None]
    table = mi_table(encoded, conditioned, per_link, how="total")
    assert set(table) == {"force_summary", "mi_encoded", "mi_conditioned", "gain_percent", "n_samples"}
    assert table["force_summary"] == "total_force_N" and table["n_samples"] == n
    assert table["mi_conditioned"] > table["mi_encoded"]
    expected = 100 * (table["mi_conditioned"] - table["mi_encoded"]) / table["mi_encoded"]
    assert table["gain_percent"] == pytest.approx(expected) and table["gain_percent"] > 0
    assert_json(table)


def test_mi_table_gain_none_when_encoded_carries_no_information(rng):
    n = 400
    force = rng.uniform(0, 1, n)
    encoded = np.ones((n, 3))  # every sample at the centroid: MI clipped to 0
    conditioned = random_directions(rng, n, 3) * force[:, None]
    table = mi_table(encoded, conditioned, force)
    assert table["mi_encoded"] == pytest.approx(0.0, abs=1e-12) and table["gain_percent"] is None
    assert_json(table)


# ----------------------------------------------------------------------------------------- perplexity rules

# n = 100, KL falls monotonically; S = 2 KL + ln(100) Perp / 100:
#   5: 3.000 + 0.230 = 3.230   30: 1.800 + 1.382 = 3.182   50: 1.700 + 2.303 = 4.003   100: 1.600 + 4.605 = 6.205
HAND_SWEEP = [(5, 1.5), (30, 0.9), (50, 0.85), (100, 0.8)]


def test_min_kl_rule_drifts_to_largest_perplexity():
    assert select_perplexity(HAND_SWEEP, "min_kl", n=100) == 100


def test_penalized_rule_picks_hand_computed_minimum():
    assert penalized_criterion(0.9, 30, 100) == pytest.approx(1.8 + math.log(100) * 0.3)
    assert select_perplexity(HAND_SWEEP, "penalized", n=100) == 30


def test_select_perplexity_accepts_recorded_rows_and_rejects_unknown_rule():
    records = [SweepRecord(p, kl, penalized_criterion(kl, p, 100)) for p, kl in HAND_SWEEP]
    assert select_perplexity(records, "penalized", n=100) == 30
    with pytest.raises(ValueError, match="unknown perplexity rule"):
        select_perplexity(records, "lowest", n=100)


# ----------------------------------------------------------------------------------------- t-SNE


def test_tsne_sweep_drops_perplexities_at_or_above_point_count(rng):
    latents = rng.normal(size=(40, 5))
    runs = []
    result = tsne_sweep(latents, perplexities=(5, 15, 40, 100), seed=0, on_run=runs.append, **FAST_TSNE)
    assert [r.perplexity for r in result.records] == runs == [5, 15]
    assert sweep_perplexities((100, 15, 5, 40, 15), 40) == ([5, 15], [40, 100], False)
    assert result.dropped_perplexities == [40, 100] and not result.fallback_perplexity
    assert result.rule == "penalized" and result.perplexity in (5, 15)
    assert result.embedding.shape == (40, 2)
    for r in result.records:
        assert r.criterion == pytest.approx(penalized_criterion(r.kl_divergence, r.perplexity, 40))
    assert result.perplexity == select_perplexity(result.records, "penalized", 40)


def test_tsne_sweep_falls_back_when_no_perplexity_is_valid(rng):
    runs = []
    result = tsne_sweep(rng.normal(size=(19, 3)), perplexities=(50, 100), rule="min_kl", on_run=runs.append,
                        **FAST_TSNE)
    assert result.fallback_perplexity and result.perplexity == pytest.approx(6.0) and runs == [result.perplexity]
    assert result.rule == "min_kl" and len(result.records) == 1
    assert_json(result.to_dict())


def test_tsne_sweep_subsamples_and_is_reproducible(rng):
    latents = rng.normal(size=(120, 6))
    first = tsne_sweep(latents, perplexities=(5, 10), max_points=50, seed=1, **FAST_TSNE)
    again = tsne_sweep(latents, perplexities=(5, 10), max_points=50, seed=1, **FAST_TSNE)
    assert first.n_points == 50 and len(np.unique(first.indices)) == 50 and first.embedding.shape == (50, 2)
    np.testing.assert_array_equal(first.indices, again.indices)
    np.testing.assert_array_equal(first.embedding, again.embedding)
    assert first.records == again.records
    out = first.to_dict()
    assert_json(out)
    assert set(out["records"][0]) == {"perplexity", "kl_divergence", "criterion"}
    assert len(out["embedding"]) == 50 and out["perplexity"] == first.perplexity


def test_tsne_sweep_rejects_unknown_rule(rng):
    with pytest.raises(ValueError):
        tsne_sweep(rng.normal(size=(20, 3)), rule="paper")


# ----------------------------------------------------------------------------------------- PCA


def test_pca_spectrum_sums_to_one_and_is_sorted(rng):
    latents = rng.normal(size=(200, 5)) * np.array([5.0, 1.0, 3.0, 0.5, 2.0])
    spectrum = pca_spectrum(latents)
    ratio = np.array(spectrum["explained_variance_ratio"])
    assert spectrum["n_components"] == 5
    assert ratio.sum() == pytest.approx(1.0)
    assert np.all(np.diff(ratio) <= 0)
    np.testing.assert_allclose(spectrum["cumulative_ratio"], np.cumsum(ratio))
    assert spectrum["cumulative_ratio"][-1] == pytest.approx(1.0)
    assert len(pca_spectrum(latents, n_components=2)["explained_variance_ratio"]) == 2
    assert_json(spectrum)


def test_pca_projection_keeps_the_dominant_direction(rng):
    latents = rng.normal(size=(300, 4)) * np.array([0.1, 10.0, 0.1, 0.1])
    projection = pca_projection(latents)
    assert projection.shape == (300, 2)
    assert abs(np.corrcoef(projection[:, 0], latents[:, 1])[0, 1]) > 0.99


# ----------------------------------------------------------------------------------------- Fig. 4C bins


def test_distance_force_bins_on_known_relation(rng):
    latents, force = symmetric_shell(rng, rng.uniform(0, 10, 500))  # distance == force exactly
    bins = distance_force_bins(latents, force, n_bins=5)
    np.testing.assert_allclose(bins.edges, np.linspace(force.min(), force.max(), 6))
    assert bins.count.sum() == len(force) and bins.normalisation == "mean"
    assert bins.distance_scale == pytest.approx(force.mean())
    which = np.clip(np.searchsorted(bins.edges, force, side="right") - 1, 0, 4)
    for b in range(5):
        np.testing.assert_allclose(bins.mean[b], (force[which == b] / force.mean()).mean())
        np.testing.assert_allclose(bins.std[b], (force[which == b] / force.mean()).std())
    assert np.all(np.diff(bins.mean) > 0)
    by_max = distance_force_bins(latents, force, n_bins=5, normalise="max")
    assert by_max.normalisation == "max" and np.nanmax(by_max.mean) <= 1.0


def test_distance_force_bins_empty_bins_become_none(rng):
    force = np.concatenate([rng.uniform(0, 1, 100), rng.uniform(9, 10, 100)])
    latents, force = symmetric_shell(rng, force)
    out = distance_force_bins(latents, force, n_bins=10).to_dict()
    assert_json(out)
    empty = [i for i, c in enumerate(out["count"]) if c == 0]
    assert empty and all(out["mean"][i] is None and out["std"][i] is None for i in empty)
    assert all(out["mean"][i] is not None for i, c in enumerate(out["count"]) if c > 0)


def test_distance_force_bins_quantile_merges_tied_edges(rng):
    force = np.concatenate([np.zeros(300), rng.uniform(1, 5, 100)])  # most samples without contact
    latents = rng.normal(size=(400, 3))
    bins = distance_force_bins(latents, force, n_bins=4, binning="quantile")
    assert bins.binning == "quantile" and len(bins.count) < 4 and bins.count.sum() == 400
    assert np.all(np.diff(bins.edges) > 0)
    with pytest.raises(ValueError):
        distance_force_bins(latents, force, binning="log")


# ----------------------------------------------------------------------------------------- plots


def test_plots_return_figures_and_save_png(rng, tmp_path):
    force = rng.uniform(0, 8, 60)
    latents_enc, latents_cond = rng.normal(size=(60, 4)), random_directions(rng, 60, 4) * force[:, None]
    embedding_enc, embedding_cond = rng.normal(size=(60, 2)), rng.normal(size=(60, 2))
    spectra = {"encoded": pca_spectrum(latents_enc), "conditioned": pca_spectrum(latents_cond)}
    bins_enc, bins_cond = distance_force_bins(latents_enc, force), distance_force_bins(latents_cond, force)
    records = [SweepRecord(p, kl, penalized_criterion(kl, p, 100)) for p, kl in HAND_SWEEP]
    figures = {  # name -> (figure, axes it should have)
        "scatter": (latent_plots.tsne_scatter(embedding_enc, force, embedding_cond, force, title="16-D"), 3),
        "pca": (latent_plots.pca_spectrum_plot(spectra), 2),
        "bins": (latent_plots.distance_force_plot(bins_enc, bins_cond.to_dict()), 1),  # object or dict
        "sweep": (latent_plots.tsne_sweep_plot(records), 2),  # KL axis and its twin for S
    }
    for name, (fig, n_axes) in figures.items():
        assert len(fig.axes) == n_axes, name
        path = save_figure(fig, tmp_path / "figs" / f"{name}.png")
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sweep_plot_marks_the_chosen_perplexity():
    rows = [dict(perplexity=p, kl_divergence=kl, criterion=penalized_criterion(kl, p, 100)) for p, kl in HAND_SWEEP]
    fig = latent_plots.tsne_sweep_plot(rows, chosen=100)
    vline = [line for line in fig.axes[0].get_lines() if line.get_linestyle() == "--"]
    assert vline and vline[0].get_xdata()[0] == 100
