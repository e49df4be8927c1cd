"""Checkpoints and runs under hostile or damaged conditions: refused payloads, a true last.ckpt, exact resume."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from vtp.data.datamodule import ShardDataModule
from vtp.model.checkpoint import CheckpointError
from vtp.training.prediction_writer import load_predictions

from conftest import CONF, fit_args, run_vtp, vtp_stderr

TESTS = Path(__file__).parent


class Payload:
    """Unpickling this runs a shell command: what a hostile checkpoint holds."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def vtp_process(args: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vtp.cli", *args], capture_output=True, text=True, **kw)


@pytest.mark.parametrize("analysis, in_process", [("latent", False), ("generative", True)])
def test_a_checkpoint_holding_code_is_refused_not_run(analysis, in_process, tmp_path, capsys):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {"latent_dim": Payload(marker)}}, evil)
    code, err = vtp_stderr(["analyze", analysis, "--ckpt_path", str(evil), "--out", str(tmp_path / "out")], in_process,
                           capsys)
    assert code == 2, err
    assert not marker.exists()
    assert "refuses to unpickle" in err and str(evil) in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_damaged_checkpoint_gives_one_line(tmp_path, capsys):
    broken = tmp_path / "broken.ckpt"
    broken.write_bytes(b"not a checkpoint")
    code, err = vtp_stderr(["analyze", "latent", "--ckpt_path", str(broken)], True, capsys)
    assert code == 2 and "cannot be read" in err and "Traceback" not in err


@pytest.mark.parametrize("key, value, message, in_process", [
    ("latent_dim", "0", "latent_dim must be >= 1, got 0", False),
    ("latent_dim", "-3", "latent_dim must be >= 1, got -3", True),
    ("hidden_dim", "0", "hidden_dim must be >= 1, got 0", True),
])
def test_bad_model_sizes_fail_in_one_line(key, value, message, in_process, tiny_data, tmp_path, capsys):
    code, err = vtp_stderr([*fit_args("proprio", tiny_data, tmp_path), f"--model.init_args.network.{key}", value],
                           in_process, capsys)
    assert code == 2 and "Traceback" not in err
    assert err.strip().splitlines()[-1] == f"vtp fit: error: {message}"  # after Lightning's "Seed set to 0"


def test_last_checkpoint_is_the_last_epoch_and_predict_writes_its_predictions(tiny_data, tmp_path, capsys):
    run_vtp(fit_args("proprio", tiny_data, tmp_path, "--trainer.max_epochs", "4"))
    last = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=True)
    assert last["epoch"] == 3  # whatever epoch was best
    assert len(list((tmp_path / "checkpoints").glob("best-*.ckpt"))) == 1

    out = tmp_path / "predictions.npz"
    run_vtp(["predict", "--config", str(CONF / "proprio.yaml"), "--data.init_args.root", str(tiny_data),
             "--trainer.logger.init_args.save_dir", str(tmp_path / "predict"),
             "--ckpt_path", str(tmp_path / "checkpoints" / "last.ckpt"), "--predictions", str(out)])
    assert str(out) in capsys.readouterr().out
    predictions = load_predictions(out)
    dm = ShardDataModule(root=str(tiny_data))
    n = dm.samples("test")
    assert predictions["next_force"].shape == (n, 20) and predictions["next_proprio"].shape == (n, 23)
    assert predictions["encoded"].shape == (n, 8) and predictions["conditioned"].shape == (n, 8)
    test_episodes = set(dm.manifest["splits"]["test"]["episodes"])
    assert len(set(predictions["key"])) == n and set(predictions["episode"]) <= test_episodes
    assert np.isfinite(predictions["next_force"]).all()


def fit_process(data: Path, run_dir: Path, *extra: str, kill_after_epoch: int | None = None) -> int:
    """A real `vtp fit` process (one torch thread, so every run computes alike); optionally SIGKILLed by
    tests/killer.py at the end of an epoch, after that epoch's last.ckpt is written."""
    env = dict(os.environ, OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    args = fit_args("proprio", data, run_dir, "--trainer.max_epochs", "4", "--data.init_args.num_workers", "1", *extra)
    if kill_after_epoch is not None:
        args += ["--trainer.callbacks+=killer.KillAfterEpoch", f"--trainer.callbacks.epoch={kill_after_epoch}"]
    proc = subprocess.run([sys.executable, "-m", "vtp.cli", *args], env=env, capture_output=True, timeout=600)
    return proc.returncode


# three `vtp fit` processes, one SIGKILLed; resuming in-process: test_a_fit_resumed_from_its_run_folder
@pytest.mark.slow
def test_a_killed_fit_resumed_from_last_ckpt_ends_as_an_uninterrupted_run(tiny_data, tmp_path):
    assert fit_process(tiny_data, tmp_path / "whole") == 0
    assert fit_process(tiny_data, tmp_path / "killed", kill_after_epoch=1) == -9
    killed = tmp_path / "killed" / "checkpoints" / "last.ckpt"
    assert torch.load(killed, weights_only=True)["epoch"] == 1
    assert fit_process(tiny_data, tmp_path / "killed", "--ckpt_path", str(killed)) == 0

    whole = torch.load(tmp_path / "whole" / "checkpoints" / "last.ckpt", weights_only=True)
    resumed = torch.load(killed, weights_only=True)
    assert ((resumed["epoch"], resumed["global_step"]) == (whole["epoch"], whole["global_step"])
            == (3, whole["global_step"]))
    for name, tensor in whole["state_dict"].items():
        assert torch.equal(tensor, resumed["state_dict"][name]), name


def test_a_fit_resumed_from_its_run_folder_logs_into_it(tiny_data, tmp_path):
    """runs/NAME/version_N/checkpoints/last.ckpt: the resumed fit continues version_N, not a new version."""
    args = ["fit", "--config", str(CONF / "proprio.yaml"), "--data.init_args.root", str(tiny_data),
            "--trainer.logger.init_args.save_dir", str(tmp_path)]
    run_vtp([*args, "--trainer.max_epochs", "1"])
    last = tmp_path / "proprio" / "version_0" / "checkpoints" / "last.ckpt"
    run_vtp([*args, "--trainer.max_epochs", "2", "--ckpt_path", str(last)])
    assert [p.name for p in (tmp_path / "proprio").iterdir()] == ["version_0"]
    assert torch.load(last, weights_only=True)["epoch"] == 1


def test_a_checkpoint_of_an_older_vtp_is_refused_in_one_line(tiny_checkpoint, tiny_data, tmp_path, capsys):
    """Statistics as model buffers (norm_mean_*), the figure settings as hyperparameters: how a vtp before 0.1.0
    wrote them, which this one refuses, naming what marks the file and what to run."""
    from vtp.inference.loading import load_model

    ckpt = torch.load(tiny_checkpoint, weights_only=True)
    state = ckpt["state_dict"]
    for key in [k for k in state if k.startswith("stats.")]:
        state["norm_" + key.removeprefix("stats.")] = state.pop(key)
    ckpt["hyper_parameters"].update(n_figure_samples=4, flow_viz_max=None)
    old = tmp_path / "old.ckpt"
    torch.save(ckpt, old)
    says = (f"checkpoint {old} was written by a vtp older than 0.1.0 (its hyperparameters hold n_figure_samples; its "
            "hyperparameters hold flow_viz_max; its statistics are under norm_* keys), which this vtp does not read: "
            "refit it with `vtp fit` on its data")
    with pytest.raises(CheckpointError) as err:
        load_model(old)
    assert str(err.value) == says
    config = next(tiny_checkpoint.parent.parent.rglob("config.yaml"))
    code, out = vtp_stderr(["test", "--config", str(config), "--ckpt_path", str(old), "--data.init_args.root",
                            str(tiny_data), "--trainer.logger.init_args.save_dir", str(tmp_path / "test")],
                           True, capsys)
    assert code == 2 and out.strip().splitlines()[-1] == f"vtp test: error: {says}"
    assert not (tmp_path / "test").exists()


def test_a_checkpoint_of_today_s_flat_hyperparameters_predicts_as_it_did(tiny_checkpoint, tmp_path):
    """The network's settings flat beside the training's, as every `vtp fit` before CVAEConfig wrote them: read
    into the network's block, with the same predictions."""
    from vtp.inference.loading import load_cvae
    from vtp.model.checkpoint import FLAT_HEADS

    ckpt = torch.load(tiny_checkpoint, weights_only=True)
    hparams = ckpt["hyper_parameters"]
    network = hparams.pop("network")
    hparams.update({k: v for k, v in network.items() if k != "heads"}, **network["heads"])
    assert set(FLAT_HEADS) <= set(hparams)
    flat = tmp_path / "flat.ckpt"
    torch.save(ckpt, flat)
    new, old = load_cvae(tiny_checkpoint), load_cvae(flat)
    assert old.hparams["network"] == new.hparams["network"] and repr(old.model) == repr(new.model)
    theirs = old.state_dict()
    assert all(torch.equal(theirs[k], v) for k, v in new.state_dict().items())  # the same network, the same weights
