"""The velocity input (proprio_t - proprio_t-1): the same values from every path that reads a split."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from vtp.cli import main
from vtp.data.datamodule import CorruptShardError, ShardDataModule
from vtp.data.velocity import velocity

from conftest import fit_args, run_vtp


def test_velocity_of_shuffled_samples():
    proprio = np.arange(12, dtype=np.float32).reshape(6, 2) ** 2
    episode, step = np.array([0, 0, 0, 1, 1, 1]), np.array([0, 1, 2, 0, 1, 2])
    expected = np.zeros_like(proprio)
    expected[[1, 2, 4, 5]] = proprio[[1, 2, 4, 5]] - proprio[[0, 1, 3, 4]]
    order = np.array([4, 0, 5, 2, 1, 3])
    np.testing.assert_array_equal(velocity(proprio[order], episode[order], step[order]), expected[order])
    with pytest.raises(ValueError, match="episode 1 step 2 has no step 1"):
        velocity(proprio[[3, 5]], episode[[3, 5]], step[[3, 5]])


def expected_velocity(held: dict) -> np.ndarray:
    return velocity(held["proprio"].numpy(), held["episode"].numpy(), held["step"].numpy())


@pytest.mark.parametrize("workers", [0, 2])
def test_every_path_gives_the_same_velocity(crossing_data, workers):
    dm = ShardDataModule(root=str(crossing_data), batch_size=3, keys=["proprio", "velocity", "action"],
                         num_workers=workers)
    held = dm.held("train")
    assert (held["step"] > 0).any() and held["velocity"].abs().sum() > 0
    np.testing.assert_array_equal(held["velocity"].numpy(), expected_velocity(held))
    by_id = {(int(e), int(s)): v for e, s, v in zip(held["episode"], held["step"], held["velocity"])}
    for epoch in (0, 1):  # shuffled shards, each worker its own: a shard's first sample takes the shard before it
        loader = dm.train_dataloader()
        loader.epoch_fn = lambda epoch=epoch: epoch
        seen = 0
        for batch in loader:
            for e, s, v in zip(batch["episode"], batch["step"], batch["velocity"]):
                assert torch.equal(v, by_id[(int(e), int(s))]), (int(e), int(s))
                seen += 1
        assert seen > 0
    raw = next(iter(dm.val_dataloader()))  # standardised: scaled by proprio's std, centred at zero
    standardised = dm.on_after_batch_transfer(dict(raw), 0)
    torch.testing.assert_close(standardised["velocity"], raw["velocity"] / dm.statistics.std["proprio"])


def test_a_shard_out_of_step_order_is_named(crossing_data):
    dm = ShardDataModule(root=str(crossing_data), batch_size=3, keys=["proprio", "velocity"])
    stream = dm.dataset("train", ordered=True)
    assert len(stream.shards) >= 3
    stream.shards = [s for i, s in enumerate(stream.shards) if i != 1]  # the third now follows the first
    with pytest.raises(CorruptShardError, match="previous step of its episode"):
        list(stream.every_sample())


def test_fit_and_analyze_with_velocity(tiny_data, tmp_path):
    run_vtp(fit_args("vision_prop", tiny_data, tmp_path, "--model.init_args.network.inputs",
                     "[vision, proprio, velocity]",
                     "--trainer.max_epochs", "1", "--test_after_fit", "true"))
    metrics = json.loads(next(tmp_path.rglob("test_metrics.json")).read_text())
    assert np.isfinite(metrics["test/rmse_proprio"]) and np.isfinite(metrics["test/rmse_force"])
    ckpt = str(tmp_path / "checkpoints" / "last.ckpt")
    assert main(["analyze", "latent", "--ckpt_path", ckpt, "--no_tsne", "--no_progress",
                 "--out", str(tmp_path / "l")]) == 0
    assert main(["analyze", "generative", "--ckpt_path", ckpt, "--probes", "rollouts", "--horizon", "3",
                 "--no_progress", "--out", str(tmp_path / "g")]) == 0
    rollouts = json.loads((tmp_path / "g" / "rollouts.json").read_text())
    assert rollouts["fed_back"] == ["proprio", "velocity"]  # the predicted change of proprio: the next velocity
