"""vtp.Predictor and `vtp export`: real checkpoints fitted by the real CLI on the tiny shards, real files
read back by ONNX Runtime and torch.jit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from vtp import Predictor
from vtp.cli import main
from vtp.core.schema import sample_key
from vtp.data.datamodule import ShardDataModule
from vtp.data.normalization import Statistics
from vtp.inference.export import export, load_exported, onnx_session, read_metadata
from vtp.inference.predictor import InputError
from vtp.model.checkpoint import CheckpointError
from vtp.model.cvae import CVAEConfig
from vtp.model.heads import Heads
from vtp.model.module import PerceptionModule
from vtp.sim.layout import FINGER
from vtp.training.prediction_writer import load_predictions

from conftest import CONF, fit_args

TOLERANCE = 1e-4  # the parity bound, exported file vs Predictor


@pytest.fixture(scope="module")
def predictor(tiny_checkpoint) -> Predictor:
    return Predictor.from_checkpoint(tiny_checkpoint)


def split_samples(root: Path, predictor: Predictor) -> tuple[list[str], dict[str, np.ndarray]]:
    """The test split's samples in stored order as the predictor's arguments (stored dtypes, physical units)."""
    keys = predictor.graph.keys  # the model's input modalities and the action: batch keys
    rows = list(ShardDataModule(root=str(root)).dataset("test", keys=keys, ordered=True))
    names = [sample_key(int(r["episode"]), int(r["step"])) for r in rows]
    return names, {spec.name: np.stack([r[spec.key].numpy() for r in rows]) for spec in predictor.specs}


def test_one_sample_and_a_batch_numpy_and_torch_give_the_same_predictions(predictor, tiny_data):
    assert predictor.inputs == ["rgb", "proprio", "action"]
    _, inputs = split_samples(tiny_data, predictor)
    batch = {k: v[:4] for k, v in inputs.items()}
    out = predictor.predict(**batch)
    assert set(out) == {"next_proprio", "next_force", "encoded", "conditioned"}
    assert out["next_proprio"].shape == (4, 23) and out["next_force"].shape == (4, 20)
    assert out["encoded"].shape == out["conditioned"].shape == (4, 8)
    assert all(isinstance(v, np.ndarray) and v.dtype == np.float32 for v in out.values())

    for i in range(4):
        one = predictor.predict(**{k: v[i] for k, v in batch.items()})
        assert one["next_force"].shape == (20,)
        for name, value in one.items():
            np.testing.assert_allclose(value, out[name][i], atol=1e-5, err_msg=name)

    positional = predictor.predict(batch["rgb"], batch["proprio"], batch["action"])
    as_torch = predictor(torch.from_numpy(batch["rgb"]), proprio=torch.from_numpy(batch["proprio"]),
                         action=torch.from_numpy(batch["action"]))
    for name, value in out.items():
        assert isinstance(as_torch[name], torch.Tensor) and as_torch[name].dtype == torch.float32
        np.testing.assert_array_equal(positional[name], value)
        np.testing.assert_allclose(as_torch[name].numpy(), value, atol=1e-6, err_msg=name)
    # float64 (numpy's default) is taken as float32
    doubled = predictor.predict(rgb=batch["rgb"], proprio=batch["proprio"].astype(np.float64),
                                action=batch["action"].tolist())
    np.testing.assert_allclose(doubled["next_proprio"], out["next_proprio"], atol=1e-6)


def test_the_predictor_predicts_what_vtp_predict_writes(predictor, tiny_checkpoint, tiny_data, tmp_path):
    path = tmp_path / "predictions.npz"
    assert main(["predict", "--config", str(CONF / "vision_prop.yaml"), "--data.init_args.root", str(tiny_data),
                 "--trainer.logger.init_args.save_dir", str(tmp_path / "predict"), "--ckpt_path", str(tiny_checkpoint),
                 "--predictions", str(path)]) == 0
    written = load_predictions(path)
    names, inputs = split_samples(tiny_data, predictor)
    order = [names.index(k) for k in written["key"]]
    out = predictor.predict(**{k: v[order] for k, v in inputs.items()})
    for name in ("next_proprio", "next_force", "encoded", "conditioned"):
        np.testing.assert_allclose(out[name], written[name], atol=1e-5, rtol=1e-5, err_msg=name)


def good_inputs(predictor: Predictor, batch: int | None = 2) -> dict[str, np.ndarray]:
    return predictor.example_inputs(batch, seed=0)


@pytest.mark.parametrize("change, message", [
    (lambda x: {**x, "rgb": x["rgb"].transpose(0, 3, 1, 2)},
     "rgb must be uint8 [64, 64, 3] (one sample) or uint8 [B, 64, 64, 3] (a batch), channels last as rgb.npy; "
     "got shape [2, 3, 64, 64]"),
    (lambda x: {**x, "rgb": x["rgb"] / 255.0}, "got float64 (an image in [0, 1]: multiply by 255 and round)"),
    (lambda x: {**x, "proprio": x["proprio"][:, :20]}, "proprio must be float32 [23] (one sample) or float32 [B, 23]"),
    (lambda x: {**x, "action": np.zeros((2, 3), dtype=np.int64)}, "action must be float32 [3] (one sample) or "
     "float32 [B, 3] (a batch), floating point in rad, m; got int64"),
    (lambda x: {k: v for k, v in x.items() if k != "action"}, "missing input 'action': float32 [3] (one sample)"),
    (lambda x: {**x, "force": np.zeros((2, 20), np.float32)},
     "this model does not take 'force'; it takes (rgb, proprio, action)"),
    (lambda x: {**x, "action": x["action"][0]}, "action is one sample but rgb, proprio are batches"),
    (lambda x: {**x, "proprio": x["proprio"][:1]}, "the inputs' batch sizes differ: rgb 2, proprio 1, action 2"),
    (lambda x: {**x, "proprio": np.where(np.arange(23) == 5, np.nan, x["proprio"]).astype(np.float32)},
     "proprio is not finite: nan at sample 0, channel 5 (finger_q05)"),
    (lambda x: {**x, "proprio": np.degrees(x["proprio"])}, "std from the training mean"),
    (lambda x: {**x, "rgb": [[1, 2]]}, "rgb must be uint8 [64, 64, 3]"),
])
def test_bad_inputs_are_refused_naming_the_argument(predictor, change, message):
    with pytest.raises(InputError) as err:
        predictor.predict(**change(good_inputs(predictor)))
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_units_check_names_the_channel_and_can_be_turned_off(tiny_checkpoint):
    strict = Predictor.from_checkpoint(tiny_checkpoint)
    lax = Predictor.from_checkpoint(tiny_checkpoint, check_units=False)
    inputs = good_inputs(strict, None)
    inputs["proprio"] = inputs["proprio"].copy()
    inputs["proprio"][21] *= 100  # q2 in cm
    with pytest.raises(InputError, match=r"proprio at sample 0, channel 21 \(q2\) is .*: q2 is in m "):
        strict.predict(**inputs)
    assert np.isfinite(lax.predict(**inputs)["next_force"]).all()


def test_a_missing_checkpoint_is_a_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        Predictor.from_checkpoint(tmp_path / "none.ckpt")


def test_a_proprio_model_takes_and_exports_only_proprio_and_action(tiny_data, tmp_path):
    torch.manual_seed(0)
    module = PerceptionModule(CVAEConfig(inputs=["proprio"], outputs=["proprio", "force"], latent_dim=8, code_dim=16,
                                         hidden_dim=32, depth=1), layout=FINGER.to_json())
    module.set_normalization(Statistics.from_dataset(tiny_data))
    predictor = Predictor(module)
    assert predictor.inputs == ["proprio", "action"]
    with pytest.raises(InputError, match="does not take 'rgb'; it takes \\(proprio, action\\)"):
        predictor.predict(**good_inputs(predictor), rgb=np.zeros((2, 64, 64, 3), np.uint8))
    path = export(predictor, tmp_path / "proprio.onnx", "onnx")
    session = onnx_session(path)
    assert [(i.name, i.type) for i in session.get_inputs()] == [("proprio", "tensor(float)"),
                                                                ("action", "tensor(float)")]
    inputs = good_inputs(predictor, 5)
    got, expected = load_exported(path)(**inputs), predictor.predict(**inputs)
    assert max(float(np.abs(got[k] - expected[k]).max()) for k in expected) <= TOLERANCE


@pytest.mark.parametrize("fmt, suffix", [("onnx", ".onnx"), ("torchscript", ".pt")])
def test_exported_file_matches_the_predictor_at_any_batch_size(fmt, suffix, predictor, tiny_checkpoint, tiny_data,
                                                                tmp_path, capsys):
    path = tmp_path / f"model{suffix}"
    assert main(["export", "--ckpt_path", str(tiny_checkpoint), "--format", fmt, "--out", str(path)]) == 0
    assert f"wrote {path} ({fmt}): inputs rgb uint8 [B, 64, 64, 3], proprio float32 [B, 23], action float32 [B, 3]" \
        in capsys.readouterr().out
    meta = read_metadata(path)
    assert [i["name"] for i in meta["inputs"]] == ["rgb", "proprio", "action"]
    assert meta["outputs"] == ["next_proprio", "next_force", "encoded", "conditioned"]

    run = load_exported(path)
    _, samples = split_samples(tiny_data, predictor)
    for n in (1, 5, len(samples["rgb"])):  # traced at batch 2
        inputs = {k: v[:n] for k, v in samples.items()}
        got, expected = run(**inputs), predictor.predict(**inputs)
        assert set(got) == set(expected)
        for name in expected:
            assert got[name].shape == expected[name].shape and got[name].dtype == np.float32
            assert float(np.abs(got[name] - expected[name]).max()) <= TOLERANCE, (fmt, n, name)


def test_onnx_file_names_its_inputs_and_outputs_and_predicts_flow(flow_checkpoint, tiny_data, tmp_path):
    predictor = Predictor.from_checkpoint(flow_checkpoint)
    path = tmp_path / "flow.onnx"
    assert main(["export", "--ckpt_path", str(flow_checkpoint), "--out", str(path)]) == 0  # onnx by default
    session = onnx_session(path)
    assert [(i.name, i.type, i.shape) for i in session.get_inputs()] == [
        ("rgb", "tensor(uint8)", ["batch", 64, 64, 3]), ("proprio", "tensor(float)", ["batch", 23]),
        ("action", "tensor(float)", ["batch", 3])]
    assert [(o.name, o.shape) for o in session.get_outputs()] == [
        ("next_proprio", ["batch", 23]), ("next_force", ["batch", 20]), ("flow", ["batch", 64, 64, 2]),
        ("encoded", ["batch", 8]), ("conditioned", ["batch", 8])]
    _, samples = split_samples(tiny_data, predictor)
    inputs = {k: v[:3] for k, v in samples.items()}
    expected = predictor.predict(**inputs)
    assert expected["flow"].shape == (3, 64, 64, 2)
    got = dict(zip([o.name for o in session.get_outputs()], session.run(None, inputs)))
    for name in expected:
        assert float(np.abs(got[name] - expected[name]).max()) <= TOLERANCE, name


def test_export_errors_are_one_line_and_exit_2(tiny_checkpoint, tmp_path, capsys):
    assert main(["export", "--ckpt_path", str(tmp_path / "none.ckpt"), "--out", str(tmp_path / "m.onnx")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vtp export: error: checkpoint ") and "not found" in err and "\n" not in err

    assert main(["export", "--ckpt_path", str(tiny_checkpoint), "--format", "tflite"]) == 2
    assert capsys.readouterr().err.strip() == "vtp export: error: --format must be onnx or torchscript, got 'tflite'"

    garbage = tmp_path / "garbage.ckpt"
    garbage.write_bytes(b"not a checkpoint")
    assert main(["export", "--ckpt_path", str(garbage)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"vtp export: error: checkpoint {garbage} cannot be read") and "\n" not in err
    assert not list(tmp_path.glob("*.onnx"))


def test_a_model_with_a_contact_head_predicts_and_exports_each_links_contact_probability(tiny_data, tmp_path):
    torch.manual_seed(0)
    module = PerceptionModule(CVAEConfig(inputs=["proprio"], outputs=["proprio", "force"], latent_dim=8, code_dim=16,
                                         hidden_dim=32, depth=1, heads=Heads(contact_weight=1.0)),
                              layout=FINGER.to_json())
    module.set_normalization(Statistics.from_dataset(tiny_data))
    predictor = Predictor(module)
    inputs = good_inputs(predictor, 5)
    out = predictor.predict(**inputs)
    assert out["next_contact"].shape == (5, 20) and ((out["next_contact"] >= 0) & (out["next_contact"] <= 1)).all()
    with torch.no_grad():
        norm = module.normalization()
        logits = module.model({"proprio": norm.standardize("proprio", torch.from_numpy(inputs["proprio"])),
                               "action": norm.standardize("action", torch.from_numpy(inputs["action"]))},
                              sample=False).contact
    np.testing.assert_allclose(out["next_contact"], torch.sigmoid(logits).numpy(), atol=1e-6)
    path = export(predictor, tmp_path / "contact.onnx", "onnx")
    got = load_exported(path)(**inputs)
    assert abs(got["next_contact"] - out["next_contact"]).max() <= TOLERANCE


def test_predict_the_predictor_and_onnx_name_every_output_the_same(tiny_data, tmp_path):
    """One table of outputs (vtp.core.modalities): the npz of `vtp predict`, Predictor.predict and the ONNX graph
    hold the same names, heads included."""
    run = tmp_path / "heads"
    assert main(fit_args("vision_prop_flow", tiny_data, run, "--trainer.max_epochs", "1",
                         "--model.init_args.network.heads.contact_weight", "1",
                         "--model.init_args.network.heads.variance_weight", "1")) == 0
    ckpt = run / "checkpoints" / "last.ckpt"
    npz = tmp_path / "predictions.npz"
    assert main(["predict", "--config", str(CONF / "vision_prop_flow.yaml"), "--data.init_args.root", str(tiny_data),
                 "--trainer.logger.init_args.save_dir", str(tmp_path / "predict"), "--ckpt_path", str(ckpt),
                 "--predictions", str(npz)]) == 0
    onnx = tmp_path / "model.onnx"
    assert main(["export", "--ckpt_path", str(ckpt), "--out", str(onnx)]) == 0
    predictor = Predictor.from_checkpoint(ckpt)
    predicted = set(predictor.predict(**predictor.example_inputs(2)))
    written = set(load_predictions(npz)) - {"key", "episode", "step"}
    exported = {o.name for o in onnx_session(onnx).get_outputs()}
    assert predicted == written == exported == {"next_proprio", "next_force", "flow", "next_contact", "next_force_std",
                                                "encoded", "conditioned"}
    assert load_predictions(npz)["flow"].shape[1:] == (64, 64, 2)  # channels-last, as flow.npy
