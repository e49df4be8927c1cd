"""A fit's checkpoints and run folder under hostile or careless use, each through the real CLI on the tiny data: a
`--ckpt_path last` whose last.ckpt runs code, a second fit on a checkpoint folder or a run folder that an earlier
fit wrote, a batch larger than the training split, fast_dev_run, a checkpoint that is missing or a folder, a full
disk under the run folder. Each asserts the exit status, the one error line, and that no input or earlier output
changed."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from cli.test_faults import FULL, error_line, folder_sha, sha256, small_disk, vtp, vtp_limited  # noqa: F401 (small_disk: a fixture)
from test_trust import Payload

from vtp.model.checkpoint import CheckpointError
from vtp.training.lightning_cli import run_lightning

from conftest import CONF, fit_args, vtp_stderr

RUNS_CODE = ("holds objects other than tensors and plain data (posix.system), which vtp refuses to unpickle (a "
             "checkpoint can run code when loaded: only a file written by `vtp fit` is safe)")


def lightning_args(verb: str, data: Path, run_dir: Path, *extra) -> list:
    """`vtp VERB` with the tiny proprio config on ``data``, its run and checkpoint folders under ``run_dir``."""
    return [verb, *fit_args("proprio", data, run_dir)[1:], *extra]


@pytest.fixture
def hostile_last(tmp_path) -> tuple[Path, Path]:
    """A checkpoint folder whose last.ckpt runs `touch MARKER` when unpickled: (that last.ckpt, MARKER)."""
    marker = tmp_path / "code-ran"
    last = tmp_path / "checkpoints" / "last.ckpt"
    last.parent.mkdir()
    torch.save({"state_dict": {}, "hyper_parameters": {"latent_dim": Payload(marker)}}, last)
    torch.load(last, weights_only=False)  # the payload is live: a load that is not weights-only runs it
    assert marker.exists()
    marker.unlink()
    return last, marker


@pytest.fixture
def finished_run(fitted, tiny_data, tmp_path) -> Path:
    """A copy of a finished 2-epoch fit in the layout of `vtp fit` without --checkpoint.dirpath:
    ``runs/proprio/version_0`` with its ``checkpoints/`` (last.ckpt, best-*.ckpt). Returns the run folder."""
    ckpt = fitted("proprio", tiny_data)
    run = tmp_path / "runs" / "proprio" / "version_0"
    shutil.copytree(ckpt.parents[1] / "proprio" / "version_0", run)
    shutil.copytree(ckpt.parent, run / "checkpoints")
    return run


# --------------------------------------------------------------------------------------------- 1. a hostile last.ckpt


@pytest.mark.parametrize("verb, forced", [("fit", False), ("test", False), ("fit", True),
                                           pytest.param("test", True, marks=pytest.mark.slow)],
                         ids=["plain-fit", "plain-test", "TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD-fit",
                              "TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD-test"])
def test_ckpt_path_last_refuses_a_last_ckpt_that_runs_code(verb, forced, hostile_last, tiny_data, tmp_path, capsys,
                                                           monkeypatch):
    last, marker = hostile_last
    before, data = sha256(last), folder_sha(tiny_data)
    if forced:  # torch's switch for loads that leave weights_only unset, in the environment of the process started
        monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    code, err = vtp_stderr(lightning_args(verb, tiny_data, tmp_path, "--ckpt_path", "last"), not forced, capsys)
    assert code == 2
    assert error_line(err, f"vtp {verb}:") == f"vtp {verb}: error: checkpoint {last} {RUNS_CODE}"
    assert not marker.exists()
    assert sha256(last) == before and folder_sha(tiny_data) == data
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoints"] and [p.name for p in last.parent.iterdir()] == \
        ["last.ckpt"], "no run folder, no lock file"


def test_a_last_ckpt_lightning_finds_itself_is_read_weights_only(hostile_last, tiny_data, tmp_path, monkeypatch):
    """The trainer vtp makes loads every checkpoint through vtp's reader: here Lightning resolves `last` itself
    (as a test after a fit does), with TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD set."""
    last, marker = hostile_last
    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    cli = run_lightning(fit_args("proprio", tiny_data, tmp_path)[1:], run=False)
    with pytest.raises(CheckpointError) as caught:
        cli.trainer.fit(cli.model, datamodule=cli.datamodule, ckpt_path="last")
    assert str(caught.value) == f"checkpoint {last} {RUNS_CODE}"
    assert not marker.exists()


# --------------------------------------------------------------------------------------------- 2. one writer per folder


def test_a_fit_on_a_checkpoint_folder_another_fit_writes_is_refused(fitted, tiny_data, tmp_path, capsys):
    from vtp.core.files import FolderLock

    shared = tmp_path / "checkpoints"
    shutil.copytree(fitted("proprio", tiny_data).parent, shared)
    args = [*fit_args("proprio", tiny_data, tmp_path / "second"), "--checkpoint.dirpath", shared]
    before = folder_sha(shared)
    with FolderLock(shared):  # as a first fit holds it while it trains, its run folder elsewhere
        code, err = vtp(args, capsys)
        assert code == 2 and error_line(err, "vtp fit:") == (
            f"vtp fit: error: {shared} is being written by process {os.getpid()}: wait for it to finish, or write "
            "into another folder")
    assert folder_sha(shared) == before and not (tmp_path / "second").exists()

    code, err = vtp(args, capsys)  # that fit has finished: its checkpoints are not written over either
    held = ", ".join(sorted(p.name for p in shared.glob("*.ckpt")))
    assert code == 2 and error_line(err, "vtp fit:") == (
        f"vtp fit: error: {shared} holds the checkpoints of an earlier fit ({held}): a new fit does not write over "
        f"them; resume that fit with --ckpt_path {shared / 'last.ckpt'}, or name another --checkpoint.dirpath")
    assert folder_sha(shared) == before and not (tmp_path / "second").exists()


def test_a_finished_run_folder_is_written_again_only_by_its_resume(finished_run, tiny_data, capsys):
    runs = finished_run.parents[1]
    args = ["fit", "--config", CONF / "proprio.yaml", "--data.init_args.root", tiny_data,
            "--trainer.logger.init_args.save_dir", runs]
    before, data = folder_sha(finished_run), folder_sha(tiny_data)
    last = finished_run / "checkpoints" / "last.ckpt"
    code, err = vtp([*args, "--trainer.logger.init_args.version", "0"], capsys)
    held = sorted(p.name for p in finished_run.iterdir() if p.name != ".vtp-lock")
    assert code == 2 and error_line(err, "vtp fit:") == (
        f"vtp fit: error: {finished_run} holds an earlier run ({', '.join(held[:3])} and {len(held) - 3} more): a new "
        f"fit does not write into it; resume that run with --ckpt_path {last}, or start a new version (another "
        "--trainer.logger.init_args.version, or none)")
    code, err = vtp([*args, "--checkpoint.dirpath", last.parent], capsys)  # a new version, the old run's checkpoints
    assert code == 2 and error_line(err, "vtp fit:").startswith(
        f"vtp fit: error: {last.parent} holds the checkpoints of an earlier fit (best-")
    assert folder_sha(finished_run) == before and [p.name for p in runs.iterdir()] == ["proprio"]
    assert [p.name for p in (runs / "proprio").iterdir()] == ["version_0"]

    code, err = vtp([*args, "--trainer.max_epochs", "3", "--ckpt_path", last], capsys)  # its resume logs on into it
    assert code == 0, err
    assert [p.name for p in (runs / "proprio").iterdir()] == ["version_0"]
    assert torch.load(last, weights_only=True)["epoch"] == 2
    assert folder_sha(tiny_data) == data


def test_a_run_whose_checkpoints_lie_outside_it_resumes_into_its_own_version(fitted, tiny_data, tmp_path,
                                                                            monkeypatch, capsys):
    """The layout `--checkpoint.dirpath CK` gives (CK beside runs/proprio/version_0): the refusal of a fresh fit
    into version_0 names CK/last.ckpt, and that resume, given as a relative path, logs on into version_0."""
    shutil.copytree(fitted("proprio", tiny_data).parents[1], tmp_path / "fit")
    monkeypatch.chdir(tmp_path)
    run, last = Path("fit/proprio/version_0"), Path("fit/checkpoints/last.ckpt")
    args = ["fit", "--config", CONF / "proprio.yaml", "--data.init_args.root", tiny_data,
            "--trainer.logger.init_args.save_dir", "fit", "--trainer.logger.init_args.version", "0",
            "--checkpoint.dirpath", last.parent]
    code, err = vtp(args, capsys)
    assert code == 2 and f"resume that run with --ckpt_path {last.resolve()}, or" in error_line(err, "vtp fit:")
    code, err = vtp([*args, "--trainer.max_epochs", "3", "--ckpt_path", last], capsys)
    assert code == 0, err
    assert [p.name for p in run.parent.iterdir()] == ["version_0"]
    assert torch.load(last, weights_only=True)["epoch"] == 2


# --------------------------------------------------------------------------------------------- 3. nothing to train on


@pytest.mark.parametrize("shards", [None, 1])
def test_a_batch_larger_than_the_training_split_is_refused_before_the_fit(shards, tiny_data, tmp_path, capsys):
    sizes = json.loads((tiny_data / "dataset.json").read_text())["splits"]["train"]["shard_sizes"]
    samples = sum(sizes[:shards])
    data = folder_sha(tiny_data)
    chosen = ("--data.init_args.train_shards", str(shards)) if shards else ()
    code, err = vtp([*fit_args("proprio", tiny_data, tmp_path / "run"), "--data.init_args.batch_size", "1000",
                     *chosen], capsys)
    assert code == 2 and error_line(err, "vtp fit:") == (
        f"vtp fit: error: --data.init_args.batch_size 1000 is larger than the {samples} training samples of "
        f"{tiny_data}{f' (--data.init_args.train_shards {shards})' if shards else ''}: an epoch drops its last "
        f"partial batch, so the fit would train on nothing; give a batch size of at most {samples}")
    assert not list(tmp_path.iterdir()) and folder_sha(tiny_data) == data


# --------------------------------------------------------------------------------------------- 4. fast_dev_run


def test_fast_dev_run_fits_and_tests_and_writes_nothing(tiny_data, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # where a writer without a run folder would put its file
    data = folder_sha(tiny_data)
    code, err = vtp([*fit_args("proprio", tiny_data, tmp_path / "run"), "--trainer.fast_dev_run", "2",
                     "--test_after_fit", "true"], capsys)
    assert code == 0, err
    assert not list(tmp_path.iterdir()), "no run folder, no checkpoint, no test_metrics.json"
    assert folder_sha(tiny_data) == data


# --------------------------------------------------------------------------------------------- 5. a bad --ckpt_path


@pytest.mark.parametrize("verb", ["fit", "test"])
def test_a_missing_or_wrong_ckpt_path_is_one_line_and_makes_no_run_folder(verb, fitted, tiny_data, tmp_path, capsys):
    folder = tmp_path / "ckpts"  # a checkpoint folder: a checkpoint, but no last.ckpt, two that could be `best`
    folder.mkdir()
    for name in ("best-a.ckpt", "best-b.ckpt"):
        shutil.copyfile(fitted("proprio", tiny_data), folder / name)
    before, data = folder_sha(folder), folder_sha(tiny_data)
    cases = {
        tmp_path / "missing.ckpt": f"checkpoint {tmp_path / 'missing.ckpt'} not found (fit writes them under "
                                   "runs/NAME/version_N/checkpoints/)",
        folder: f"checkpoint {folder} is a folder: name a .ckpt file (a fit's checkpoint folder holds last.ckpt and "
                "best-*.ckpt)",
        "last": f"--ckpt_path last: {folder} holds no last.ckpt (a fit writes one after each epoch); name the "
                "checkpoint file, or leave out --ckpt_path to start a new fit",
        "best": f"--ckpt_path best: {folder} holds 2 checkpoints besides last.ckpt (best-a.ckpt, best-b.ckpt); name "
                "the checkpoint file to load",
    }
    for ckpt, line in cases.items():
        code, err = vtp(lightning_args(verb, tiny_data, tmp_path / "run", "--checkpoint.dirpath", folder,
                                       "--ckpt_path", ckpt), capsys)
        assert code == 2 and error_line(err, f"vtp {verb}:") == f"vtp {verb}: error: {line}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpts"], "no run folder"
    assert folder_sha(folder) == before and folder_sha(tiny_data) == data


# --------------------------------------------------------------------------------------------- 6. a full disk


@pytest.mark.parametrize("disk, room, name", [
    ("tmpfs", 12288, "config.yaml"),  # 3 blocks: the two lock files and the event file's first, none for config's
    # config.yaml's 1 and the event file's second, none left for hparams.yaml; or, where TensorBoard's writer thread
    # flushes the event file's second block after hparams.yaml, the event file's, whose write names no file
    ("tmpfs", 20480, "hparams.yaml"),
    ("fsize", 2000, "config.yaml"),  # config.yaml is over 2 kB, the lock and event files under 100 bytes then
])
def test_a_full_disk_under_the_run_folder_names_the_file_and_its_disk(disk, room, name, small_disk,  # noqa: F811
                                                                      tiny_data, tmp_path):
    data = folder_sha(tiny_data)
    if disk == "tmpfs":
        runs = small_disk(room) / "runs"
        done = subprocess.run([sys.executable, "-m", "vtp.cli", *fit_args("proprio", tiny_data, runs)],
                              capture_output=True, text=True)
        code, err = done.returncode, done.stderr
    else:
        runs = tmp_path / "runs"
        done = vtp_limited(room, fit_args("proprio", tiny_data, runs))
        code, err = done.returncode, done.stderr
    run = runs / "proprio" / "version_0"
    assert code == 2
    line = error_line(err, "vtp fit:")
    found = re.fullmatch(rf"vtp fit: error: cannot write {re.escape(str(run / name))}: {FULL}(?: \((.*)\))?; "
                         "nothing was left under that name", line)
    if not found and name == "hparams.yaml":  # the event file's second block came first: it names the folder
        found = re.fullmatch(rf"vtp fit: error: cannot write in {re.escape(str(run))}: {FULL} \((.*)\)", line)
        assert found, line
        assert yaml.safe_load((run / name).read_text())["network"], "hparams.yaml is whole"
        assert not list(run.glob("*.tmp")) and folder_sha(tiny_data) == data
        return
    assert found, line
    free = re.search(r"(\d+) free", found.group(2) or "")
    assert (free is not None and int(free.group(1)) < 3 * 2**20) == (disk == "tmpfs"), line  # the small disk's
    assert not (run / name).exists() and not list(run.glob("*.tmp"))
    assert folder_sha(tiny_data) == data
