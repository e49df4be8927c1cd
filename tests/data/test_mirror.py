"""The mirror augmentation: the simulator's scene is symmetric across the x-z plane, and the reflection of a
batch is that of its physical readings."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
import torch

from vtp.cli import main
from vtp.core.modalities import BATCH_KEYS
from vtp.data.config import load_data_config
from vtp.data.integrity import read_manifest
from vtp.data.mirror import check_keys, mirror_arrays, mirror_pose, signed, symmetry_problems
from vtp.data.normalization import Statistics
from vtp.data.writer import generate
from vtp.model import PerceptionModule
from vtp.model.augment import mirror_batch
from vtp.model.cvae import CVAEConfig
from vtp.sim.config import SimConfig
from vtp.sim.episode import Simulation, episode_rng
from vtp.sim.layout import FINGER

from conftest import CONF, fit_args, run_vtp


def run_scene(mirrored: bool, steps: int) -> list:
    """The default scene of episode 3, the arm driven toward its first box and down onto it; ``mirrored``: the
    scene and every command reflected."""
    cfg = SimConfig()
    sim = Simulation(cfg)
    sim.reset(episode_rng(0, 3))
    sign = -1.0 if mirrored else 1.0
    (x, y, _), _ = pb.getBasePositionAndOrientation(sim.boxes[0].uid, physicsClientId=sim.client)
    if mirrored:
        for box in sim.boxes:
            pose = pb.getBasePositionAndOrientation(box.uid, physicsClientId=sim.client)
            pb.resetBasePositionAndOrientation(box.uid, *mirror_pose(*pose), physicsClientId=sim.client)
    goal = np.array([sign * (np.arctan2(y, x) + 0.05), cfg.arm.q2_range[0], np.hypot(x, y)])
    sim.step_forces(cfg.settle_steps - cfg.substeps)
    readings = [sim.observe(sim.step_forces(cfg.substeps))]
    command, step = np.array(cfg.arm.initial), np.array([0.08, 0.01, 0.02])
    for _ in range(steps):
        command = command + np.clip(goal - command, -step, step)
        sim.robot.command(command, duration=1.0 / cfg.log_hz)
        readings.append(sim.observe(sim.step_forces(cfg.substeps)))
        readings[-2].flow = sim.flow(readings[-2], readings[-1])  # from this reading to the next
    sim.close()
    return readings[:-1]


def test_the_mirrored_scene_gives_the_mirrored_readings():
    plain, mirrored = run_scene(False, 8), run_scene(True, 8)
    touched = [t for t, r in enumerate(plain) if r.force.max() > 0.5]
    assert touched, "the arm never pressed on the box"
    first = touched[0]
    for t, (a, b) in enumerate(zip(plain, mirrored)):
        if t < first:  # free motion: the same to float precision
            np.testing.assert_allclose(a.proprio, signed(FINGER)["proprio"] * b.proprio, atol=1e-6)
            assert a.force.max() == b.force.max() == 0.0
        differs = np.abs(a.rgb.astype(int) - b.rgb[:, ::-1].astype(int)).max(-1) > 8
        assert differs.mean() < 0.1, t  # the renderer's rasterisation puts some edges a pixel apart
        flow_error = np.abs(a.flow - mirror_arrays({"flow": b.flow}, FINGER)["flow"]).max(-1)
        assert np.median(flow_error) < 0.01 and (flow_error > 0.5).mean() < 0.1, t  # edges again
        np.testing.assert_allclose(a.object_distance, b.object_distance, atol=2e-3)
    # where the tip first presses on the box, the contact agrees to a few percent
    a, b = plain[first], mirrored[first]
    assert np.abs(a.force - b.force).max() < 0.05 * a.force.max()
    np.testing.assert_allclose(a.proprio, signed(FINGER)["proprio"] * b.proprio, atol=2e-3)


def test_mirror_arrays_is_an_involution_with_the_documented_signs():
    rng = np.random.default_rng(0)
    sample = {"proprio": rng.normal(size=(4, 23)).astype(np.float32),
              "action": rng.normal(size=(4, 3)).astype(np.float32),
              "next_force": rng.random((4, 20)).astype(np.float32),
              "vision": rng.integers(0, 255, (4, 64, 64, 3), np.uint8),
              "flow": rng.normal(size=(4, 64, 64, 2)).astype(np.float16)}
    once = mirror_arrays(sample, FINGER)
    np.testing.assert_array_equal(once["proprio"][:, [0, 2, 21, 22]], sample["proprio"][:, [0, 2, 21, 22]])
    np.testing.assert_array_equal(once["proprio"][:, [1, 19, 20]], -sample["proprio"][:, [1, 19, 20]])
    np.testing.assert_array_equal(once["action"][:, 0], -sample["action"][:, 0])
    np.testing.assert_array_equal(once["next_force"], sample["next_force"])
    np.testing.assert_array_equal(once["vision"], sample["vision"][:, :, ::-1])
    np.testing.assert_array_equal(once["flow"][..., 0], -sample["flow"][:, :, ::-1, 0])
    assert once["vision"].dtype == np.uint8 and once["flow"].dtype == np.float16
    for key, value in mirror_arrays(once, FINGER).items():
        np.testing.assert_array_equal(value, sample[key])
    with pytest.raises(KeyError, match="no rule for batch keys \\['depth'\\]"):
        check_keys(["proprio", "depth"])


def test_mirror_batch_reflects_the_physical_readings_of_the_chosen_rows(tiny_data):
    norm = Statistics.from_dataset(tiny_data)
    rng = np.random.default_rng(1)
    physical = {"proprio": rng.normal(size=(64, 23)).astype(np.float32),
                "velocity": rng.normal(0, 0.01, size=(64, 23)).astype(np.float32),
                "action": rng.normal(0, 0.02, size=(64, 3)).astype(np.float32),
                "next_force": rng.random((64, 20)).astype(np.float32),
                "vision": rng.integers(0, 255, (64, 64, 64, 3)).astype(np.float32),
                "flow": rng.normal(size=(64, 64, 64, 2)).astype(np.float32)}
    images = {"vision", "flow"}

    def standardised(arrays):
        laid_out = {k: np.ascontiguousarray(v.transpose(0, 3, 1, 2) if k in images else v) for k, v in arrays.items()}
        return {k: norm.standardize(BATCH_KEYS[k][1], torch.from_numpy(v)) for k, v in laid_out.items()}

    batch, reflected = standardised(physical), standardised(mirror_arrays(physical, FINGER))
    out = mirror_batch(batch, norm, 0.5, FINGER, torch.Generator().manual_seed(0))
    rows = torch.isclose(out["action"][:, 0], reflected["action"][:, 0], atol=1e-5) & \
        ~torch.isclose(out["action"][:, 0], batch["action"][:, 0], atol=1e-5)
    assert 10 < rows.sum() < 54  # about half the samples, chosen per sample
    for key in physical:
        torch.testing.assert_close(out[key][rows], reflected[key][rows], atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(out[key][~rows], batch[key][~rows])
    assert all(torch.equal(mirror_batch(batch, norm, 0.0, FINGER)[k], v) for k, v in batch.items())
    with pytest.raises(ValueError, match="mirror is a probability"):
        PerceptionModule(CVAEConfig(["proprio"], ["force"]), mirror=1.5, layout=FINGER.to_json())


def test_fit_with_mirror_trains_and_refuses_an_asymmetric_scene(tiny_data, tmp_path, capsys):
    assert not list(symmetry_problems(read_manifest(tiny_data)["config"]["sim"]))
    run_vtp(fit_args("vision_prop", tiny_data, tmp_path / "run", "--model.init_args.mirror", "0.5",
                     "--trainer.max_epochs", "1"))
    assert (tmp_path / "run" / "checkpoints" / "last.ckpt").is_file()

    cfg = load_data_config(CONF / "data_tiny.yaml")
    cfg.episodes, cfg.steps, cfg.shard_size, cfg.min_shards = 3, 4, 4, 1
    cfg.sim.arm.q1_range = (-0.5, 1.0)
    lopsided = tmp_path / "lopsided"
    generate(cfg, lopsided, progress=False)
    problems = list(symmetry_problems(read_manifest(lopsided)["config"]["sim"]))
    assert problems == ["arm.q1_range [-0.5, 1.0] is not symmetric about 0 (boxes and waypoints are drawn from it)"]
    capsys.readouterr()
    assert main(fit_args("proprio", lopsided, tmp_path / "lopsided_run", "--model.init_args.mirror", "0.5")) == 2
    err = capsys.readouterr().err
    assert "vtp fit: error:" in err and "arm.q1_range [-0.5, 1.0] is not symmetric" in err and "mirror 0" in err
    assert main(fit_args("proprio", lopsided, tmp_path / "lopsided_run", "--trainer.max_epochs", "1",
                         "--data.init_args.batch_size", "4")) == 0  # its 4 training samples fill one batch


def test_a_mirrored_training_step_scores_the_mirror_images_against_their_own_targets(tiny_data):
    """mirror=1 must train on the reflected inputs *and* targets: the same loss as training without it on a batch
    reflected beforehand (the first wiring reflected the inputs only)."""
    from vtp.data.datamodule import ShardDataModule

    dm = ShardDataModule(tiny_data, keys=["proprio", "next_proprio", "velocity", "action", "force", "next_force"],
                         num_workers=0, in_memory=True, batch_size=16)
    dm.setup("fit")
    batch = dm.on_after_batch_transfer(next(iter(dm.train_dataloader())), 0)
    losses = []
    for p, given in ((1.0, batch), (0.0, mirror_batch(batch, dm.statistics, 1.0, FINGER))):
        torch.manual_seed(0)
        model = PerceptionModule(CVAEConfig(["proprio", "velocity"], ["proprio", "force"]), mirror=p,
                                 kl_warmup_steps=0, layout=FINGER.to_json())
        model.set_normalization(dm.statistics)
        torch.manual_seed(1)
        if p == 0.0:
            torch.rand(len(batch["action"]))  # what mirror_batch draws before the latent's noise
        losses.append(model.training_step(dict(given), 0))
    torch.testing.assert_close(losses[0], losses[1])
