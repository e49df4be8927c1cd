"""A second robot end to end: the 12-link finger with a 96x96 camera (tests/conf/data_tiny_finger12.yaml, the tiny
configs/data/finger12.yaml) through `vtp data`, `vtp baselines`, `vtp fit` of each case, `vtp test`, `vtp analyze
latent`, `vtp export` and vtp.Predictor, every size read from the dataset's layout; and `vtp control`, whose tasks
are the 20-link finger's, refusing it in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from vtp import Predictor
from vtp.data.config import load_data_config
from vtp.data.dataset_layout import layout_of
from vtp.data.writer import generate
from vtp.inference.export import load_exported
from vtp.inference.predictor import InputError
from vtp.model.checkpoint import read_checkpoint
from vtp.sim.layout import finger_layout

from conftest import CONF, run_vtp, vtp_stderr

TINY12 = CONF / "data_tiny_finger12.yaml"
LINKS, PROPRIO, SIZE = 12, 15, 96
CASES = {"proprio": ("proprio", "force"), "vision_prop": ("proprio", "force"),
         "vision_prop_flow": ("proprio", "force", "flow")}  # tests/conf's tiny case -> its outputs
ONE_EPOCH = ("--trainer.max_epochs", "1")


@pytest.fixture(scope="module")
def finger12(tmp_path_factory) -> Path:
    """6 episodes x 12 transitions of the 12-link finger, with the baselines of its data folder fitted (`vtp test`
    prints a model beside them)."""
    data = tmp_path_factory.mktemp("finger12") / "data"
    assert generate(load_data_config(TINY12), data, progress=False) is not None
    run_vtp(["baselines", "--data", str(data)])
    return data


@pytest.fixture(scope="module", params=list(CASES))
def case(request, fitted, finger12) -> tuple[str, Path]:
    """(case, last.ckpt) of each case fitted for one epoch on the 12-link finger's data."""
    return request.param, fitted(request.param, finger12, *ONE_EPOCH)


def test_the_data_record_the_12_link_finger_and_the_baselines_read_its_sizes(finger12):
    manifest = json.loads((finger12 / "dataset.json").read_text())
    assert layout_of(manifest) == finger_layout(LINKS, SIZE)
    assert manifest["contact_share"] > 0 and manifest["object_contact_share"] > 0  # it touches the boxes
    baselines = json.loads((finger12 / "baselines.json").read_text())
    assert baselines["features"]["blind"] == f"standardised proprio [{PROPRIO}] and action [3]"
    assert baselines["targets"] == f"standardised next_proprio - proprio [{PROPRIO}] and next_force [{LINKS}]"
    assert f"object_distance[{LINKS}]" in baselines["features"]["privileged"]
    assert "privileged_mlp" in baselines["models"] and not baselines["privileged_skipped"]


def test_each_case_fits_tests_and_predicts_the_12_link_finger(case, finger12, tmp_path, capsys):
    name, ckpt = case
    layout = finger_layout(LINKS, SIZE)
    assert read_checkpoint(ckpt)["hyper_parameters"]["layout"] == layout.to_json()  # the robot it was trained on
    config = next(ckpt.parents[1].rglob("config.yaml"))
    capsys.readouterr()
    run_vtp(["test", "--config", str(config), "--ckpt_path", str(ckpt), "--data.init_args.root", str(finger12),
             "--trainer.logger.init_args.save_dir", str(tmp_path / "test")])
    out = capsys.readouterr().out
    assert "| MLP (256, 256) | proprio, action |" in out and "| **this model** |" in out  # beside the baselines
    metrics = json.loads(next((tmp_path / "test").rglob("test_metrics.json")).read_text())
    assert all(np.isfinite(metrics[f"test/rmse_{m}"]) for m in CASES[name])
    assert f"test/rmse_force/link{LINKS - 1:02d}" in metrics and f"test/rmse_force/link{LINKS:02d}" not in metrics

    predictor = Predictor.from_checkpoint(ckpt)
    inputs = predictor.example_inputs(2, seed=0)
    assert inputs["proprio"].shape == (2, PROPRIO) and ("rgb" in inputs) == (name != "proprio")
    got = predictor.predict(**inputs)
    assert got["next_proprio"].shape == (2, PROPRIO) and got["next_force"].shape == (2, LINKS)
    assert ("flow" in got) == ("flow" in CASES[name])
    for key, shape in (("rgb", (2, SIZE, SIZE, 3)), ("flow", (2, SIZE, SIZE, 2))):
        assert key not in {**inputs, **got} or {**inputs, **got}[key].shape == shape, key
    with pytest.raises(InputError, match=rf"proprio must be float32 \[{PROPRIO}\]"):  # the default finger's 23
        predictor.predict(**{**inputs, "proprio": np.zeros((2, 23), np.float32)})

    path = tmp_path / f"{name}.onnx"
    run_vtp(["export", "--ckpt_path", str(ckpt), "--out", str(path)])
    exported = load_exported(path)(**inputs)
    for key, value in got.items():
        np.testing.assert_allclose(exported[key], value, atol=1e-4, err_msg=key)


def test_the_latent_analysis_reads_the_12_links(case, tmp_path):
    name, ckpt = case
    out = tmp_path / "latent"
    run_vtp(["analyze", "latent", "--ckpt_path", str(ckpt), "--no_tsne", "--no_progress", "--out", str(out)])
    latents = np.load(out / "latents.npz")
    assert latents["force"].shape == (len(latents["encoded"]), LINKS)  # each link's force, in N
    assert json.loads((out / "latent.json").read_text())["n_samples"] == len(latents["encoded"])
    assert (out / "table1.md").is_file()


def test_vtp_control_refuses_another_robot_in_one_line(fitted, finger12, tmp_path, capsys):
    ckpt = fitted("proprio", finger12, *ONE_EPOCH)  # one case is enough: the refusal reads the model's layout
    code, err = vtp_stderr(["control", "--ckpt_path", str(ckpt), "--task", "touch", "--out", str(tmp_path), "--quiet"],
                           True, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"vtp control: error: {ckpt} was trained on simulated soft finger, {LINKS} links")
    assert "vtp control's tasks are written for the simulated 20-link finger" in err
    # a task in the 12-link finger's scene is refused as well, before any episode runs
    task = tmp_path / "touch12.yaml"
    task.write_text(yaml.safe_dump({"task": "touch", "episodes": 1, "max_steps": 2, "scene": str(TINY12),
                                    "controllers": ["random"]}))
    code, err = vtp_stderr(["control", "--task", str(task), "--out", str(tmp_path), "--quiet"], True, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert f"the scene {TINY12} holds simulated soft finger, {LINKS} links" in err


@pytest.mark.parametrize("verb", ["test", "predict"])
def test_a_checkpoint_given_another_robot_s_data_is_refused_in_one_line(verb, fitted, finger12, tiny_data, tmp_path,
                                                                      capsys):
    """The 12-link finger's model on the 20-link finger's data (and back): what differs, named, before any batch."""
    for ckpt, data, trained, held in ((fitted("proprio", finger12, *ONE_EPOCH), tiny_data, LINKS, 20),
                                      (fitted("proprio", tiny_data, *ONE_EPOCH), finger12, 20, LINKS)):
        argv = [verb, "--config", str(CONF / "proprio.yaml"), "--data.init_args.root", str(data),
                "--ckpt_path", str(ckpt), "--trainer.logger.init_args.save_dir", str(tmp_path / verb)]
        code, err = vtp_stderr(argv, True, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert f"the model was trained on simulated soft finger, {trained} links" in err
        assert f"holds simulated soft finger, {held} links" in err and "proprio:" in err
    assert not list(tmp_path.rglob("*.npz"))
