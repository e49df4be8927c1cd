"""Modality dropout: a model trained to go without an input predicts from the others."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from vtp import Predictor
from vtp.cli import main
from vtp.data.datamodule import ShardDataModule
from vtp.model import PerceptionCVAE, PerceptionModule
from vtp.model.cvae import CVAEConfig
from vtp.sim.layout import FINGER

from conftest import TINY_MODEL as TINY
from conftest import make_batch


def batch(n: int = 4) -> dict[str, torch.Tensor]:
    """The model's inputs of a batch: the frame, proprio, its velocity and the action."""
    return {k: v for k, v in make_batch(n=n).items() if k in ("vision", "proprio", "velocity", "action")}


def test_an_absent_input_takes_the_learned_code():
    cvae = PerceptionCVAE(CVAEConfig(["vision", "proprio", "velocity"], ["proprio", "force"], residual=True, **TINY),
                          FINGER, droppable=["vision", "proprio", "velocity"]).eval()
    b = batch()
    with torch.no_grad():
        cvae.absent_codes["vision"].normal_()
        everywhere = torch.ones(4, dtype=torch.bool)
        masked = cvae.encode(b, absent={"vision": everywhere})
        left_out = cvae.encode({k: v for k, v in b.items() if k != "vision"})
        torch.testing.assert_close(masked, left_out)
        assert not torch.allclose(cvae.encode(b)[0], masked[0])
        partly = cvae.encode(b, absent={"vision": torch.tensor([True, False, True, False])})[0]
        torch.testing.assert_close(partly[[0, 2]], masked[0][[0, 2]])
        torch.testing.assert_close(partly[[1, 3]], cvae.encode(b)[0][[1, 3]])
        # without proprio at t, its change cannot be added to it: only force is predicted
        out = cvae({k: v for k, v in b.items() if k not in ("proprio", "velocity")}, sample=False)
        assert set(out.predictions) == {"force"}
    plain = PerceptionCVAE(CVAEConfig(["vision", "proprio"], ["force"], **TINY), FINGER)
    with pytest.raises(KeyError, match="no 'vision'"):
        plain.encode({k: v for k, v in b.items() if k != "vision"})
    with pytest.raises(ValueError, match="not inputs"):
        PerceptionCVAE(CVAEConfig(["proprio"], ["force"], **TINY), FINGER, droppable=["vision"])


@pytest.mark.parametrize("kwargs, message", [
    ({"modality_dropout": {"force": 0.3}}, "not inputs"),
    ({"modality_dropout": {"vision": 1.0}}, r"in \[0, 1\)"),
    ({"absent_inputs": ["vision"]}, "trained with modality_dropout"),
    ({"absent_inputs": ["flow"]}, "not inputs"),
])
def test_bad_dropout_settings_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PerceptionModule(CVAEConfig(["vision", "proprio", "velocity"], ["proprio", "force"], **TINY), **kwargs,
                         layout=FINGER.to_json())


def test_velocity_goes_with_proprio():
    module = PerceptionModule(CVAEConfig(["vision", "proprio", "velocity"], ["proprio", "force"], **TINY),
                              modality_dropout={"proprio": 0.5}, absent_inputs=["proprio"], layout=FINGER.to_json())
    assert module.dropout == {"proprio": 0.5, "velocity": 0.0} and module.absent == ["proprio", "velocity"]
    assert set(module.model.absent_codes) == {"proprio", "velocity"}


@pytest.fixture(scope="module")
def dropout_checkpoint(fitted, tiny_data) -> Path:
    """The run folder of vision_prop with velocity, fitted for 2 epochs with vision and proprio dropped at random."""
    return fitted("vision_prop", tiny_data, "--model.init_args.network.inputs", "[vision, proprio, velocity]",
                  "--model.init_args.modality_dropout", "{vision: 0.5, proprio: 0.5}").parents[1]


def test_test_without_an_input(dropout_checkpoint, tiny_data, tmp_path):
    ckpt = dropout_checkpoint / "checkpoints" / "last.ckpt"
    results = {}
    for absent in ("[]", "[vision]", "[proprio]"):
        out = tmp_path / absent.strip("[]")
        assert main(["test", "--config", str(next(dropout_checkpoint.rglob("config.yaml"))),
                     "--ckpt_path", str(ckpt), "--model.init_args.absent_inputs", absent,
                     "--trainer.logger.init_args.save_dir", str(out)]) == 0
        results[absent] = json.loads(next(out.rglob("test_metrics.json")).read_text())
    assert all(np.isfinite(r["test/rmse_force"]) for r in results.values())
    assert "test/rmse_proprio" in results["[vision]"] and "test/rmse_proprio" not in results["[proprio]"]
    assert len({r["test/rmse_force"] for r in results.values()}) == 3  # three different inputs, three results
    for r in results.values():  # the rollouts go without the absent inputs, as the test step does
        assert r["test/rollout1_rmse_force"] == pytest.approx(r["test/rmse_force"], rel=1e-5)
    assert "test/rollout1_rmse_proprio" in results["[vision]"]
    assert "test/rollout1_rmse_proprio" not in results["[proprio]"]

    predictor = Predictor.from_checkpoint(ckpt)
    dm = ShardDataModule(str(tiny_data), keys=["vision", "proprio", "velocity", "action"], num_workers=0)
    sample = {k: v[:3].numpy() for k, v in dm.held("test").items()}
    rgb, proprio, velocity, action = (sample[k] for k in ("vision", "proprio", "velocity", "action"))
    full = predictor.predict(rgb=rgb, proprio=proprio, velocity=velocity, action=action)
    blind = predictor.predict(rgb=None, proprio=proprio, velocity=velocity, action=action)
    seeing = predictor.predict(rgb=rgb, proprio=None, velocity=None, action=action)
    assert set(seeing) == {"next_force", "encoded", "conditioned"} and "next_proprio" in blind
    assert not np.allclose(full["next_force"], blind["next_force"])
