"""configs/vision_prop_touch.yaml: configs/vision_prop.yaml with the force sensors at t as a fourth input, a real
fit and test of it on the tiny data, and its one difference from the paper's vision case."""

from __future__ import annotations

import json

import yaml

from conftest import REPO, run_vtp

CONFIGS = REPO / "configs"


def test_the_touch_config_is_vision_prop_with_force_as_an_input():
    touch, vision = (yaml.safe_load((CONFIGS / f"{c}.yaml").read_text()) for c in ("vision_prop_touch", "vision_prop"))
    assert touch["model"]["init_args"]["network"]["inputs"] == ["vision", "proprio", "velocity", "force"]
    touch["model"]["init_args"]["network"]["inputs"] = vision["model"]["init_args"]["network"]["inputs"]
    touch["trainer"]["logger"]["init_args"]["name"] = vision["trainer"]["logger"]["init_args"]["name"]
    assert touch == vision


def test_the_touch_config_fits_and_tests_on_the_tiny_data(tiny_data, tmp_path):
    runs = tmp_path / "runs"
    run_vtp(["fit", "--config", str(CONFIGS / "vision_prop_touch.yaml"), "--data.init_args.root", str(tiny_data),
             "--data.init_args.num_workers", "0", "--data.init_args.batch_size", "16",
             "--trainer.logger.init_args.save_dir", str(runs),
             "--checkpoint.dirpath", str(runs / "checkpoints"), "--trainer.max_epochs", "1",
             "--trainer.enable_progress_bar", "false", "--model.init_args.network.hidden_dim", "32",
             "--model.init_args.network.latent_dim", "8", "--test_after_fit", "true"])
    [metrics] = runs.glob("vision_prop_touch/version_*/test_metrics.json")
    result = json.loads(metrics.read_text())
    assert result["test/rmse_force"] > 0 and "test/rollout2_rmse_force" in result
