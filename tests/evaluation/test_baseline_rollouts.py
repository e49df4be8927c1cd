"""The MLP baselines rolled out (vtp.evaluation.baseline_rollouts): k = 1 is `vtp baselines`' one-step row, the
windows are the model's, a k longer than every episode is said once; `vtp baselines` writes them, and the data
curve puts them beside the models' (vtp.evaluation.data_curve)."""

from __future__ import annotations

import json

import pytest

from vtp.cli import main
from vtp.data.datamodule import ShardDataModule
from vtp.evaluation.baseline_rollouts import ROLLED, rollout_baselines
from vtp.evaluation.baselines import fit_baselines

ONE_STEP = ("rmse_force", "rmse_proprio", "rmse_proprio_rad", "rmse_proprio_m", "contact_auroc_onset")


def test_one_step_rollout_is_the_baseline_row(tiny_data):
    dm = ShardDataModule(str(tiny_data), num_workers=0)
    one_step = fit_baselines(dm, log=lambda line: None)["models"]
    lines: list[str] = []
    rolled = rollout_baselines(dm, steps=(16, 1, 2, 4), log=lines.append)
    assert sorted(rolled) == sorted(ROLLED)
    for name, figures in rolled.items():
        for metric in ONE_STEP:
            if metric in one_step[name]["metrics"]:
                expected = one_step[name]["metrics"][metric]
                assert figures[f"rollout1_{metric}"] == pytest.approx(expected, rel=1e-6), metric
        assert [figures[f"rollout{k}_n_windows"] for k in (1, 2, 4)] == [12, 11, 9]  # one test episode of 12 steps
        assert figures["rollout4_rmse_force"] >= 0 and "rollout4_rmse_proprio_m" in figures
        assert not any(k.startswith("rollout16_") for k in figures)
    assert sum("no rollout of k = 16 steps" in line for line in lines) == 1


def test_a_step_below_one_is_refused(tiny_data):
    with pytest.raises(ValueError, match=r"the rollout steps must be whole numbers of steps >= 1, got \[0\]"):
        rollout_baselines(ShardDataModule(str(tiny_data), num_workers=0), steps=(0, 1))


def test_baselines_write_the_rollouts_beside_the_one_step_rows(tiny_data, tmp_path):
    assert main(["baselines", "--data", str(tiny_data), "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "baselines.json").read_text())
    for name in ROLLED:
        metrics = result["models"][name]["metrics"]
        assert metrics["rollout1_rmse_force"] == pytest.approx(metrics["rmse_force"], rel=1e-6)
        assert {f"rollout{k}_rmse_force" for k in (1, 2, 4, 8)} <= set(metrics)
    page = (tmp_path / "baselines.md").read_text()
    assert "## Open-loop rollouts" in page and "| MLP (256, 256) [proprio, velocity, action] | 8 | 5 | " in page


def test_baselines_without_rollouts(tiny_data, tmp_path):
    assert main(["baselines", "--data", str(tiny_data), "--out", str(tmp_path), "--rollout_steps"]) == 0
    metrics = json.loads((tmp_path / "baselines.json").read_text())["models"]["mlp"]["metrics"]
    assert "rmse_force" in metrics and not any(k.startswith("rollout") for k in metrics)
    assert "Open-loop rollouts" not in (tmp_path / "baselines.md").read_text()


def test_the_data_curve_puts_the_k_step_figures_of_runs_and_baselines_side_by_side(next_distance_checkpoint,
                                                                                     tiny_data, tmp_path, capsys):
    assert main(["baselines", "--data", str(tiny_data), "--out", str(tmp_path / "baselines")]) == 0
    run = next_distance_checkpoint.parents[1]  # fitted with --test_after_fit true: its test_metrics.json has k-steps
    capsys.readouterr()
    assert main(["data-curve", str(tmp_path / "baselines"), str(run), "--out", str(tmp_path / "curve")]) == 0
    table = (tmp_path / "curve" / "data_curve.md").read_text()
    assert "Open-loop rollouts, force RMSE (N) of the k-th step" in table
    assert "Open-loop rollouts, onset AUROC of the k-th step" in table
    assert "| model | training samples | runs | k = 1 | k = 2 | k = 4 | k = 8 |" in table
    assert "| MLP (proprio, velocity, action) | 48 | 1 | " in table and "| vtp proprio+velocity | 48 | 1 | " in table
    (group,) = [g for g in json.loads((tmp_path / "curve" / "data_curve.json").read_text())["curves"]
                if g["model"] == "vtp proprio+velocity"]
    assert group["mean"]["test/rollout1_rmse_force"] == pytest.approx(group["mean"]["test/rmse_force"], rel=1e-5)
