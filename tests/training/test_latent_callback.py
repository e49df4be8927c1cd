"""LatentSpaceMonitor inside a real `vtp fit` on the tiny data (`vtp analyze latent`:
tests/analysis/test_latent_report.py)."""

from __future__ import annotations

import math

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from vtp.training.callbacks import LatentSpaceMonitor

from conftest import fit_args, run_vtp

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TINY_VAL, TINY_LATENT = 12, 8  # tests/conf: 6 episodes x 12 steps, latent_dim 8
FIGURE_TAGS = ("latent/fig4_tsne", "latent/pca_spectrum", "latent/fig4c_distance_force")


def finite(x) -> bool:
    return x is not None and math.isfinite(x)


def test_monitor_logs_mi_figures_and_projector_during_fit(tiny_data, tmp_path):
    run_vtp(fit_args(
        "vision_prop", tiny_data, tmp_path,
        "--trainer.callbacks+=vtp.training.callbacks.LatentSpaceMonitor",
        "--trainer.callbacks.every_n_epochs=1", "--trainer.callbacks.perplexities=[2,5]",
    ))
    log_dir = tmp_path / "vision_prop" / "version_0"
    events = EventAccumulator(str(log_dir), size_guidance={"images": 0, "scalars": 0, "tensors": 0})
    events.Reload()
    tags = events.Tags()

    enc, cond = events.Scalars("latent/mi_encoded"), events.Scalars("latent/mi_conditioned")
    assert len(enc) == len(cond) == 2  # two epochs, every epoch, none in the sanity check
    assert all(finite(e.value) and e.value >= 0 for e in enc + cond)
    gains = {e.step: e.value for e in events.Scalars("latent/mi_gain_percent")} if (
        "latent/mi_gain_percent" in tags["scalars"]) else {}
    for e, c in zip(enc, cond):  # the gain is logged whenever it is defined, and is the gain
        if e.value > 1e-12:
            assert gains[e.step] == pytest.approx(100 * (c.value - e.value) / e.value, rel=1e-4, abs=1e-3)

    for tag in FIGURE_TAGS:
        images = events.Images(tag)
        assert len(images) == 2 and images[-1].width > 100 and images[-1].encoded_image_string.startswith(PNG_MAGIC)

    projector = (log_dir / "projector_config.pbtxt").read_text()
    for space in ("encoded", "conditioned"):
        assert f'tensor_name: "latent/{space}:' in projector
        runs = sorted(log_dir.glob(f"*/latent%2f{space}"))
        assert len(runs) == 2
        rows = (runs[-1] / "tensors.tsv").read_text().strip().splitlines()
        assert len(rows) == TINY_VAL and all(len(r.split("\t")) == TINY_LATENT for r in rows)
        header, *meta = (runs[-1] / "metadata.tsv").read_text().strip().splitlines()
        columns = header.split("\t")
        assert len(columns) >= 2 and columns[0] == "total_force_N" and "episode" in columns
        assert len(meta) == TINY_VAL
        assert {line.split("\t")[1] for line in meta} <= {"yes", "no"}
        assert all(float(line.split("\t")[0]) >= 0 for line in meta)


def test_monitor_rejects_bad_settings():
    for bad in (dict(every_n_epochs=0), dict(force_summary="mean"), dict(tsne_rule="lowest"), dict(perplexities=[])):
        with pytest.raises(ValueError):
            LatentSpaceMonitor(**bad)
