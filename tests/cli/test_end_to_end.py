"""Long end-to-end checks, excluded from the default run: `make test-slow` (or pytest -m slow)."""

from __future__ import annotations

import json

import pytest

from vtp.cli import main

from conftest import REPO, run_vtp


@pytest.mark.slow
def test_vision_prop_on_the_small_dataset_beats_the_persistence_baseline(tmp_path):
    data = tmp_path / "small"
    assert main(["data", "--config", str(REPO / "configs/data/small.yaml"), "--out", str(data), "--quiet"]) == 0
    run_vtp(["fit", "--config", str(REPO / "configs/vision_prop.yaml"), "--data.init_args.root", str(data),
             "--trainer.max_epochs", "10", "--trainer.logger.init_args.save_dir", str(tmp_path / "runs"),
             "--checkpoint.dirpath", str(tmp_path / "ckpt"), "--test_after_fit", "true",
             "--trainer.enable_progress_bar", "false"])
    metrics = json.loads(next((tmp_path / "runs").rglob("test_metrics.json")).read_text())
    for m in ("proprio", "force"):
        assert metrics[f"test/rmse_{m}"] < metrics[f"test/baseline_rmse_{m}"], m
