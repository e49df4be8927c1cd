"""`vtp test`'s open-loop rollouts (vtp.training.multistep): k = 1 is the one-step test, longer k have their
windows, a k longer than every episode is said once and has no figures."""

from __future__ import annotations

import json

import pytest

from tests.conftest import CONF, run_vtp
from vtp.cli import main
from vtp.evaluation.rollout_metrics import windows

ONE_STEP = ("rmse_force", "rmse_proprio", "rmse_proprio_rad", "rmse_proprio_m", "rmse_flow", "contact_auroc_onset")


def metrics_of_test(ckpt, data, folder, *extra) -> dict:
    """test_metrics.json of `vtp test` of ``ckpt`` on ``data``, writing under ``folder``."""
    run_vtp(["test", "--config", str(next(ckpt.parents[1].rglob("config.yaml"))), "--ckpt_path", str(ckpt),
             "--data.init_args.root", str(data), "--trainer.logger.init_args.save_dir", str(folder), *extra])
    (path,) = folder.rglob("test_metrics.json")
    return json.loads(path.read_text())


def test_tiny_data_test_split_is_one_episode_of_twelve_steps(tiny_data):
    """What the window counts below rest on: 12 test samples, in one episode."""
    assert len(windows([0] * 12, range(12), 4)) == 9
    assert len(windows([0, 0, 1, 1], [0, 1, 0, 1], 2)) == 2
    assert windows([0, 0, 0], [0, 2, 3], 2).tolist() == [[1, 2]]  # a gap breaks a run
    assert windows([0] * 3, range(3), 4).shape == (0, 4)


CHECKPOINTS = {"velocity": lambda get: get("velocity_checkpoint"),
               "contact_head": lambda get: get("head_checkpoint")("--model.init_args.network.heads.contact_weight",
                                                                  "1.0"),
               "vision_flow": lambda get: get("flow_checkpoint")}


@pytest.mark.parametrize("model", list(CHECKPOINTS))
def test_one_step_rollout_is_the_test_step(request, tiny_data, tmp_path, capsys, model):
    """k = 1 scores the one-step test's predictions (in range, the head's probability as the contact score, the
    flow's RMSE); k = 2 and 4 have 11 and 9 windows of the 12-step test episode; k = 16 none, which one line says."""
    ckpt = CHECKPOINTS[model](request.getfixturevalue)
    capsys.readouterr()
    metrics = metrics_of_test(ckpt, tiny_data, tmp_path, "--rollouts.steps", "[1, 2, 4, 16]")
    out = capsys.readouterr().out
    for name in ONE_STEP:
        if f"test/{name}" in metrics:
            assert metrics[f"test/rollout1_{name}"] == pytest.approx(metrics[f"test/{name}"], rel=1e-5, abs=1e-7), name
    assert "test/rollout1_rmse_force" in metrics and "test/rollout1_rmse_proprio_rad" in metrics
    assert [metrics[f"test/rollout{k}_n_windows"] for k in (1, 2, 4)] == [12, 11, 9]
    assert metrics["test/rollout4_rmse_force"] >= 0 and "test/rollout4_rmse_proprio_m" in metrics
    assert not any(k.startswith("test/rollout16_") for k in metrics)
    assert out.count("no rollout of k = 16 steps") == 1
    assert "| k | windows | force RMSE (N) | proprio angle RMSE (rad) | proprio position RMSE (m) |" in out
    assert "| 4 | 9 | " in out


def test_rollouts_can_be_turned_off_and_refuse_a_step_below_one(velocity_checkpoint, tiny_data, tmp_path, capsys):
    metrics = metrics_of_test(velocity_checkpoint, tiny_data, tmp_path, "--rollouts.enabled", "false")
    assert "test/rmse_force" in metrics and not any("rollout" in k for k in metrics)
    capsys.readouterr()
    code = main(["test", "--config", str(CONF / "proprio.yaml"), "--ckpt_path", str(velocity_checkpoint),
                 "--data.init_args.root", str(tiny_data), "--trainer.logger.init_args.save_dir", str(tmp_path / "bad"),
                 "--rollouts.steps", "[0, 2]"])
    err = capsys.readouterr().err
    assert code == 2 and "--rollouts.steps must be whole numbers of steps >= 1, got [0]" in err
    assert len(err.strip().splitlines()) == 1


def test_fit_with_test_after_fit_writes_the_rollouts(next_distance_checkpoint):
    """`vtp fit --test_after_fit true` tests with the rollouts on, by default k = 1, 2, 4, 8."""
    (path,) = next_distance_checkpoint.parents[1].rglob("test_metrics.json")
    metrics = json.loads(path.read_text())
    steps = {int(k.split("_")[0].removeprefix("test/rollout")) for k in metrics if "rollout" in k}
    assert sorted(steps) == [1, 2, 4, 8]
    assert metrics["test/rollout1_rmse_force"] == pytest.approx(metrics["test/rmse_force"], rel=1e-5)


def test_the_figures_do_not_depend_on_how_many_windows_roll_out_together(flow_checkpoint, tiny_data):
    """A flow model (frames warped and fed back) rolled out 1024 windows at a time, or 4: the same figures."""
    from vtp.analysis.loading import load_datamodule
    from vtp.inference.loading import load_model
    from vtp.training.multistep import rollout_metrics

    model, dm = load_model(flow_checkpoint), load_datamodule(flow_checkpoint, tiny_data, num_workers=0)
    whole, blocks = (rollout_metrics(model, dm, (1, 4), block=block) for block in (1024, 4))
    assert whole.keys() == blocks.keys() and "rollout4_rmse_flow" in whole
    for key, value in whole.items():
        assert blocks[key] == pytest.approx(value, rel=1e-5, abs=1e-7), key
