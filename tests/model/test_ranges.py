"""A sensor's declared range (a touch sensor's force >= 0): recorded in the layout and dataset.json, given by
DatasetWriter's layout or an import mapping, and kept by the model's predictions, the Predictor's and the
export's, while the loss reads the decoders' own outputs; a range that cannot be is refused in one line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from cli.test_faults import error_line, folder_sha, vtp
from training.test_adaptive_recipe import MAPPING, write_robot

from vtp import Predictor
from vtp.core.layout import Channels, Layout, LayoutError
from vtp.data import DatasetWriter
from vtp.data.normalization import Statistics, standardize
from vtp.inference.export import load_exported
from vtp.model.cvae import CVAEConfig
from vtp.model.module import PerceptionModule
from vtp.model.trained import physical_outputs
from vtp.sim.layout import FINGER

from conftest import TINY_MODEL, fit_args, run_vtp

TOUCH = Layout(Channels.named("q", 2, "rad"), Channels.named("u", 2, "1"), Channels.named("touch", 2, "N", low=0.0),
               robot="two touch sensors")


@pytest.fixture(scope="module")
def touch_robot(tmp_path_factory) -> Path:
    """Twelve episodes of a 2-joint arm whose two touch sensors read 0 out of contact, written by DatasetWriter
    with TOUCH's layout."""
    root = tmp_path_factory.mktemp("touch") / "data"
    rng = np.random.default_rng(0)
    with DatasetWriter(root, TOUCH, min_shards=1, progress=False) as writer:
        for _ in range(12):
            angle = np.cumsum(rng.normal(0, 0.1, (11, 2)), 0)
            writer.add_episode({"proprio": angle.astype(np.float32),
                                "force": np.maximum(0.0, rng.normal(0.0, 1.0, (11, 2))).astype(np.float32),
                                "action": rng.uniform(-1, 1, (10, 2)).astype(np.float32)})
    return root


def test_a_range_is_recorded_in_dataset_json_and_read_back(touch_robot):
    recorded = json.loads((touch_robot / "dataset.json").read_text())["modalities"]
    assert recorded["force"]["low"] == [0.0, 0.0] and "high" not in recorded["force"]
    assert Layout.from_json(recorded) == TOUCH
    low, high = TOUCH.bounds("force")
    assert low.tolist() == [0.0, 0.0] and high.tolist() == [np.inf, np.inf] and TOUCH.bounds("proprio") is None
    # our finger declares none: its layout and dataset.json are what they were
    assert all(FINGER.bounds(m) is None for m in ("proprio", "action", "force"))
    assert not {"low", "high"} & {k for m in ("proprio", "action", "force") for k in FINGER.to_json()[m]}


@pytest.mark.parametrize("low, high, says", [
    ([0.0], None, "1 low bounds for 2 channels ['touch00', 'touch01']"),
    ([1.0, 0.0], [2.0, -1.0], "channel touch01's low bound is above its high bound"),
    (["zero", 0.0], None, "low bound 'zero' is not a finite number (null: no bound)"),
])
def test_a_range_that_cannot_be_is_refused(low, high, says):
    entry = {**TOUCH.to_json(), "force": {"names": ["touch00", "touch01"], "units": ["N", "N"], "low": low,
                                          "high": high}}
    with pytest.raises(LayoutError) as err:
        Layout.from_json(entry, "dataset.json: modalities")
    assert str(err.value) == f"dataset.json: modalities: {says}"


def test_vtp_fit_refuses_a_dataset_json_whose_range_is_crossed_in_one_line(touch_robot, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(touch_robot, data)
    manifest = json.loads((data / "dataset.json").read_text())
    manifest["modalities"]["force"]["high"] = [-1.0, None]
    (data / "dataset.json").write_text(json.dumps(manifest))
    before = folder_sha(data)
    code, err = vtp(fit_args("proprio", data, tmp_path / "runs"), capsys)
    assert code == 2, err
    assert error_line(err, "vtp fit:") == (f"vtp fit: error: {data / 'dataset.json'}: modalities: channel touch00's "
                                           "low bound is above its high bound")
    assert folder_sha(data) == before and not (tmp_path / "runs").exists()


def touch_module(layout: Layout) -> PerceptionModule:
    """A tiny untrained proprio -> proprio, force model of ``layout``, whose statistics put its force predictions
    about 3 N below zero: what a range must keep them from."""
    torch.manual_seed(0)
    module = PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY_MODEL),
                              layout=layout.to_json()).eval()
    module.set_normalization(Statistics(layout, {"proprio": {"mean": [0.0, 0.0], "std": [1.0, 1.0]},
                                                 "action": {"mean": [0.0, 0.0], "std": [1.0, 1.0]},
                                                 "force": {"mean": [-3.0, -3.0], "std": [1.0, 1.0]}}))
    return module


def test_the_module_predicts_and_scores_within_the_range_and_trains_on_the_decoder_s_outputs():
    unbounded = Layout(TOUCH.proprio, TOUCH.action, Channels.named("touch", 2, "N"), robot=TOUCH.robot)
    bounded, free = touch_module(TOUCH), touch_module(unbounded)
    batch = {"proprio": torch.randn(64, 2), "action": torch.randn(64, 2), "next_proprio": torch.randn(64, 2),
             "force": torch.randn(64, 2), "next_force": torch.randn(64, 2)}
    with torch.no_grad():
        raw = free.predict_step(batch, 0)["next_force"]
        kept = bounded.predict_step(batch, 0)["next_force"]
        assert raw.min() < 0 and kept.min() == 0.0  # the range is what keeps them there
        torch.testing.assert_close(kept, raw.clamp_min(0.0))
        _, scored = bounded.validation_step(batch, 0)["force"]  # what the validation and test metrics score
        torch.testing.assert_close(scored, kept, atol=1e-5, rtol=0)
        torch.manual_seed(1)
        loss = bounded.compute_loss(batch, "val")[0]
        torch.manual_seed(1)
        assert torch.equal(loss, free.compute_loss(batch, "val")[0])  # the loss: the decoders' own outputs


def test_the_predictor_and_the_export_keep_a_fitted_model_s_force_in_range(fitted, touch_robot, tmp_path):
    ckpt = fitted("proprio", touch_robot, "--trainer.max_epochs", "1")
    predictor = Predictor.from_checkpoint(ckpt, check_units=False)
    assert predictor.layout == TOUCH
    inputs = predictor.example_inputs(512, seed=0)
    inputs["proprio"] = inputs["proprio"] * 30  # far from the training data, where an MLP's output goes anywhere
    graph = predictor.graph
    with torch.no_grad():  # the network's own force, in N, without the range
        raw = physical_outputs(graph.cvae(standardize({k: torch.from_numpy(v) for k, v in inputs.items()},
                                                      graph.normalization()), sample=False), graph.normalization())
    assert raw["next_force"].min() < 0
    got = predictor.predict(**inputs)
    assert got["next_force"].min() == 0.0
    np.testing.assert_allclose(got["next_force"], raw["next_force"].clamp_min(0.0).numpy(), atol=1e-6)
    path = tmp_path / "touch.onnx"
    run_vtp(["export", "--ckpt_path", str(ckpt), "--out", str(path)])
    exported = load_exported(path)(**inputs)
    assert exported["next_force"].min() >= 0.0
    np.testing.assert_allclose(exported["next_force"], got["next_force"], atol=1e-4)


def test_an_import_mapping_declares_a_range_in_its_own_units(tmp_path):
    mapping = {**MAPPING, "force": {"key": "touch", "units": "mN", "low": 5, "high": [None, 4000]}}
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(mapping))
    run_vtp(["data", "import", "--format", "hdf5", str(write_robot(tmp_path / "robot.hdf5", episodes=3, steps=3)),
             "--mapping", str(tmp_path / "map.yaml"), "--out", str(tmp_path / "data"), "--quiet"])
    force = json.loads((tmp_path / "data" / "dataset.json").read_text())["modalities"]["force"]
    assert force["low"] == [0.005, 0.005] and force["high"] == [None, 4.0]


@pytest.mark.parametrize("force, says", [
    ({"key": "touch", "units": "N", "low": [0]},
     "{mapping}: force.low: 1 bounds for 2 channels (touch: 2); one for all, or one per channel (null: none)"),
    ({"key": "touch", "units": "N", "low": "zero"},
     "{mapping}: force.low: a number (every channel's bound, in the mapping's units) or a list of one per channel "
     "(null: none)"),
    ({"key": "touch", "units": "N", "low": 1, "high": 0},
     "{mapping}: force: channel touch_0's low bound is above its high bound"),
], ids=["count", "word", "crossed"])
def test_a_mapping_s_bad_range_is_one_line_exit_2_and_writes_nothing(force, says, tmp_path, capsys):
    source = write_robot(tmp_path / "robot.hdf5", episodes=3, steps=3)
    (tmp_path / "map.yaml").write_text(yaml.safe_dump({**MAPPING, "force": force}))
    before = folder_sha(tmp_path)
    code, err = vtp(["data", "import", "--format", "hdf5", source, "--mapping", tmp_path / "map.yaml", "--out",
                     tmp_path / "data", "--quiet"], capsys)
    assert code == 2, err
    assert error_line(err, "vtp data import:") == "vtp data import: " + says.format(mapping=tmp_path / "map.yaml")
    assert folder_sha(tmp_path) == before and not (tmp_path / "data").exists()
