"""The command-line front of every verb: a bad `vtp fit | validate | test | predict` argument is one line and a
hint, not LightningCLI's whole usage; Ctrl-C exits 130 with one line saying what was kept and how to go on."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import torch
import yaml
from lightning.pytorch.callbacks import Callback
from test_faults import error_line, folder_sha, sha256, vtp

from conftest import CONF, fit_args

# --------------------------------------------------------------------------------------------- bad arguments

BAD_ARGUMENTS = {  # what is wrong: (the arguments after the tiny fit's, the line after "vtp fit: error: ")
    "an unknown key": (["--model.init_args.bogus", "1"],
                       "--model.init_args.bogus: not an option of vtp.model.PerceptionModule"),
    "a float for an int": (["--trainer.max_epochs", "1e12"], "--trainer.max_epochs: expected int, got 1e12"),
    "not a subclass": (["--model.class_path", "torch.nn.Linear"],
                       "--model: import path torch.nn.Linear does not correspond to a subclass of PerceptionModule"),
    "an unknown option": (["--bogus", "1"], "unrecognized arguments: --bogus 1"),
    "no such class": (["--trainer.callbacks+=nope.Nope"], "--trainer.callbacks: nope.Nope: no module named 'nope'"),
}


@pytest.mark.parametrize("fault", list(BAD_ARGUMENTS))
def test_a_bad_fit_argument_is_one_line_and_a_hint(fault, tiny_data, tmp_path, capsys):
    extra, line = BAD_ARGUMENTS[fault]
    config, data = sha256(CONF / "proprio.yaml"), folder_sha(tiny_data)
    code, err = vtp(fit_args("proprio", tiny_data, tmp_path / "run", *extra), capsys)
    assert code == 2 and error_line(err, "vtp fit:") == f"vtp fit: error: {line}; see vtp fit --help"
    assert "usage:" not in err and "Given value" not in err, err
    assert sha256(CONF / "proprio.yaml") == config and folder_sha(tiny_data) == data
    assert not (tmp_path / "run").exists()


def test_a_missing_config_file_is_one_line_and_a_hint(tmp_path, capsys):
    missing = tmp_path / "missing.yaml"
    code, err = vtp(["fit", "--config", missing], capsys)
    assert code == 2 and error_line(err, "vtp fit:") == (
        f"vtp fit: error: --config: file does not exist: '{missing}'; see vtp fit --help")
    assert "usage:" not in err and list(tmp_path.iterdir()) == []


def test_a_bad_value_in_a_config_file_names_its_key(tiny_data, tmp_path, capsys):
    """The value comes from a file, not the command line: the line names its key all the same."""
    config = tmp_path / "bad.yaml"
    config.write_text(yaml.safe_dump({"model": {"init_args": {"network": {"latent_dim": 1.5}}}}))
    before = sha256(config)
    code, err = vtp(["test", "--config", CONF / "proprio.yaml", "--config", config, "--data.init_args.root", tiny_data],
                    capsys)
    assert code == 2 and error_line(err, "vtp test:") == (
        "vtp test: error: --model.init_args.network.latent_dim: expected int, got 1.5; see vtp test --help")
    assert sha256(config) == before and [p.name for p in tmp_path.iterdir()] == ["bad.yaml"]


# --------------------------------------------------------------------------------------------- Ctrl-C


def ctrl_c(proc: subprocess.Popen) -> str:
    """Ctrl-C to ``proc``'s process group, as a terminal sends it; what it printed on stderr after. Pressed
    again every 10 s while it runs, as a user would (a KeyboardInterrupt that lands in a finalizer is printed
    and lost there); a process still running a minute later is killed, and the test fails."""
    for _ in range(6):
        os.killpg(proc.pid, signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=10)
            return err if isinstance(err, str) else err.decode()
        except subprocess.TimeoutExpired:
            pass
    os.killpg(proc.pid, signal.SIGKILL)
    pytest.fail(f"still running a minute after Ctrl-C: {proc.communicate()[1]}")


def test_ctrl_c_in_fit_keeps_last_ckpt_and_says_how_to_resume(tiny_data, tmp_path):
    """A real SIGINT to the process group of `vtp fit` once it has written last.ckpt, as a terminal's Ctrl-C."""
    run = tmp_path / "run"
    last = run / "checkpoints" / "last.ckpt"
    config, data = sha256(CONF / "proprio.yaml"), folder_sha(tiny_data)
    args = fit_args("proprio", tiny_data, run, "--trainer.max_epochs", "1000")
    proc = subprocess.Popen([sys.executable, "-m", "vtp.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 240
    while not last.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, f"vtp fit ended before last.ckpt was seen: {proc.communicate()[1]}"
    err = ctrl_c(proc)
    assert proc.returncode == 130, err
    kept = last.resolve()
    epoch = torch.load(kept, weights_only=True)["epoch"]
    assert error_line(err, "vtp fit:") == (f"vtp fit: interrupted; last.ckpt of epoch {epoch} kept in {kept.parent}, "
                                           f"rerun the same command with --ckpt_path {kept} to resume")
    assert "Detected KeyboardInterrupt" not in err
    assert sha256(CONF / "proprio.yaml") == config and folder_sha(tiny_data) == data


class CtrlCOnFirstBatch(Callback):
    """Ctrl-C, a real SIGINT to this process, as the first batch of a test, validation or prediction starts."""

    def _interrupt(self, *args) -> None:
        os.kill(os.getpid(), signal.SIGINT)

    on_test_batch_start = on_validation_batch_start = on_predict_batch_start = _interrupt


@pytest.mark.parametrize("verb", ["validate", "test", "predict"])
def test_ctrl_c_in_an_evaluation_keeps_nothing_and_gives_sigint_back(verb, fitted, tiny_data, tmp_path, capsys):
    ckpt = fitted("proprio", tiny_data)
    before, data, handler = sha256(ckpt), folder_sha(tiny_data), signal.getsignal(signal.SIGINT)
    predictions = tmp_path / "predictions.npz"
    args = [verb, "--config", CONF / "proprio.yaml", "--data.init_args.root", tiny_data, "--ckpt_path", ckpt,
            "--trainer.logger.init_args.save_dir", tmp_path / "runs",
            "--trainer.callbacks+=test_cli_errors.CtrlCOnFirstBatch"]
    try:
        code, err = vtp([*args, *(["--predictions", predictions] if verb == "predict" else [])], capsys)
        assert signal.getsignal(signal.SIGINT) is handler, "Lightning's SIG_IGN left in place"
    except KeyboardInterrupt:
        pytest.fail(f"Ctrl-C in vtp {verb} escaped main()")
    finally:
        signal.signal(signal.SIGINT, handler)
    assert code == 130
    assert error_line(err, f"vtp {verb}:") == f"vtp {verb}: interrupted; nothing kept, rerun the same command"
    assert "Detected KeyboardInterrupt" not in err
    assert sha256(ckpt) == before and folder_sha(tiny_data) == data and not predictions.exists()


def test_ctrl_c_in_a_verb_of_its_own_is_one_line(tiny_data, tmp_path):
    """`vtp data floor` does not handle Ctrl-C itself: main() does, once the floor's simulation is under way."""
    out, data = tmp_path / "floor", folder_sha(tiny_data)
    command = ["data", "floor", "--data", str(tiny_data), "--out", str(out), "--branches", "1000"]  # minutes of work
    proc = subprocess.Popen([sys.executable, "-m", "vtp.cli", *command], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            bufsize=0, start_new_session=True)
    seen = b""
    while b"floor " not in seen and (chunk := proc.stderr.read(256)):  # its progress bar: the simulation started
        seen += chunk
    assert proc.poll() is None, f"vtp data floor ended before it started simulating: {seen.decode()}"
    err = seen.decode() + ctrl_c(proc)
    assert proc.returncode == 130, err
    assert error_line(err, "vtp data floor:") == "vtp data floor: interrupted; rerun the same command"
    assert folder_sha(tiny_data) == data and not out.exists()
