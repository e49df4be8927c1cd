"""The faults of issue #31, each on the real CLI and real tiny data: an output over its own input, two writers of
one folder, a full disk, a checkpoint that cannot be read, a recording merged twice, a refused merge's leftovers,
numeric flags out of range. Each asserts the one error line, the exit status, and that no input changed.

A full disk is a 3 MB tmpfs filled up to a few bytes where the test may mount one (root), else (and also) the
file-size limit (RLIMIT_FSIZE) in a subprocess, which fails a write with EFBIG as a full disk fails it with
ENOSPC."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from vtp import Predictor
from vtp.cli import main
from vtp.core.files import FolderLock
from vtp.data.shards import PARTS
from vtp.model.checkpoint import CheckpointError

from conftest import CONF, TINY, fit_args, task_yaml

LIMITED = textwrap.dedent("""
    import resource, signal, sys
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead of a kill
    limit = int(sys.argv[1])
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    from vtp.cli import main
    sys.exit(main(sys.argv[2:]))
""")
FULL = r"(no space left on device|file too large \(the file-size limit, ulimit -f\))"


# --------------------------------------------------------------------------------------- helpers


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def folder_sha(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` by relative path, its sha256."""
    return {str(p.relative_to(folder)): sha256(p) for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def vtp(argv: list, capsys) -> tuple[int, str]:
    """`vtp ARGV` in this process: its exit status and what it printed on stderr."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in argv])
    except SystemExit as stop:  # an argparse error
        code = stop.code
    return code, capsys.readouterr().err


def error_line(err: str, prefix: str) -> str:
    """The one error line of ``err`` (beside it only noise: pybullet's banner, Lightning's seed log, warnings)."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith(prefix)]
    assert len(lines) == 1, err
    others = [line for line in err.splitlines() if "rror:" in line and line != lines[0]]
    assert not others, err
    return lines[0]


def vtp_limited(limit: int, argv: list) -> subprocess.CompletedProcess:
    """`vtp ARGV` in a subprocess whose files may not grow past ``limit`` bytes."""
    return subprocess.run([sys.executable, "-c", LIMITED, str(limit), *map(str, argv)], capture_output=True,
                          text=True, timeout=600)


@pytest.fixture
def small_disk(tmp_path):
    """``small_disk(free)``: a folder on a 3 MB tmpfs with only about ``free`` bytes left (skipped where this
    process may not mount one)."""
    mounted = []

    def make(free: int) -> Path:
        mount = tmp_path / f"disk{len(mounted)}"
        mount.mkdir()
        try:
            done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mount)], capture_output=True,
                                  text=True)
        except FileNotFoundError:
            pytest.skip("no mount command: the file-size limit variant stands in")
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip()}): the file-size limit variant stands in")
        mounted.append(mount)
        filler = shutil.disk_usage(mount).free - free
        if filler > 0:
            (mount / "filler").write_bytes(bytes(filler))
        return mount

    yield make
    for mount in mounted:
        subprocess.run(["umount", str(mount)], capture_output=True)


def assert_whole_or_absent(folder: Path) -> None:
    """No temporary file left, and every file that is there complete (JSON parses, PNG ends, npz loads)."""
    for path in folder.rglob("*"):
        assert not path.name.endswith(".tmp"), path
        if path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".png":
            assert path.read_bytes().endswith(b"IEND\xaeB`\x82"), path
        elif path.suffix == ".npz":
            with np.load(path) as f:
                [f[k] for k in f.files]


def assert_shards_whole(out: Path) -> None:
    """Every shard under its final name matches its record in .parts/ (what was complete is kept)."""
    for shard in out.glob("*.tar"):
        record = json.loads((out / PARTS / f"{shard.name}.json").read_text())
        assert sha256(shard) == record["sha256"], shard
    assert not list(out.glob("*.tmp")) and not (out / "dataset.json").exists()


@pytest.fixture
def checkpoint(tiny_checkpoint, tmp_path) -> Path:
    """A copy of the tiny vision_prop checkpoint: a test that fails to protect it spoils no other test."""
    copy = tmp_path / "model.ckpt"
    shutil.copyfile(tiny_checkpoint, copy)
    return copy


# --------------------------------------------------------------------------------------- 1. outputs over inputs


def test_export_refuses_its_own_checkpoint_and_an_existing_out(checkpoint, tmp_path, capsys):
    before = sha256(checkpoint)
    os.link(checkpoint, tmp_path / "alias.ckpt")
    for out in (checkpoint, tmp_path / "alias.ckpt", tmp_path / "." / checkpoint.name):
        code, err = vtp(["export", "--ckpt_path", checkpoint, "--out", out], capsys)
        assert code == 2
        assert error_line(err, "vtp export:") == \
            f"vtp export: error: --out {out} is the checkpoint it reads: name another --out"
    existing = tmp_path / "model.onnx"
    existing.write_bytes(b"an earlier export")
    code, err = vtp(["export", "--ckpt_path", checkpoint, "--out", existing], capsys)
    assert code == 2 and error_line(err, "vtp export:") == \
        f"vtp export: error: {existing} exists: pass --overwrite to replace it, or name another --out"
    assert existing.read_bytes() == b"an earlier export"
    code, err = vtp(["export", "--ckpt_path", checkpoint, "--out", existing, "--overwrite"], capsys)
    assert code == 0, err
    assert existing.stat().st_size > 10_000 and not list(tmp_path.glob("*.tmp"))
    assert sha256(checkpoint) == before


def test_predict_refuses_to_write_over_its_inputs_or_an_existing_file(checkpoint, tiny_data, tmp_path, capsys):
    before, data = sha256(checkpoint), folder_sha(tiny_data)
    args = ["predict", "--config", CONF / "vision_prop.yaml", "--data.init_args.root", tiny_data, "--ckpt_path",
            checkpoint, "--trainer.logger.init_args.save_dir", tmp_path / "runs"]
    shard = tiny_data / "test-000000.tar"
    for out, what in ((checkpoint, "the checkpoint"), (shard, "the data's shard test-000000.tar")):
        code, err = vtp([*args, "--predictions", out], capsys)
        assert code == 2 and error_line(err, "vtp predict:") == \
            f"vtp predict: error: --predictions {out} is {what} it reads: name another --predictions"
    existing = tmp_path / "predictions.npz"
    existing.write_bytes(b"earlier predictions")
    code, err = vtp([*args, "--predictions", existing], capsys)
    assert code == 2 and error_line(err, "vtp predict:") == (
        f"vtp predict: error: {existing} exists: pass --overwrite true to replace it, or name another --predictions")
    assert existing.read_bytes() == b"earlier predictions"
    assert sha256(checkpoint) == before and folder_sha(tiny_data) == data


def test_writers_refuse_a_file_where_their_output_folder_goes(tiny_data, checkpoint, tmp_path, capsys):
    data, before = folder_sha(tiny_data), sha256(checkpoint)
    for argv, prefix in ((["baselines", "--data", tiny_data, "--out", checkpoint], "vtp baselines:"),
                         (["data", "preview", "--data", tiny_data, "--out", tiny_data / "dataset.json"],
                          "vtp data preview:")):
        code, err = vtp(argv, capsys)
        assert code == 2, err
        line = error_line(err, prefix)
        assert "is a file, not a folder" in line or "dataset.json it reads" in line, line
    assert folder_sha(tiny_data) == data and sha256(checkpoint) == before


# --------------------------------------------------------------------------------------- 2. two writers, one folder


def test_a_second_vtp_data_on_a_busy_folder_is_refused_and_the_first_finishes(tmp_path, capsys):
    out = tmp_path / "data"
    args = ["data", "--config", TINY, "--out", out, "--episodes", "12", "--quiet"]
    first = subprocess.Popen([sys.executable, "-m", "vtp.cli", *map(str, args)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    lock = out / ".vtp-lock"
    deadline = time.monotonic() + 120
    while not (lock.is_file() and lock.read_text().strip() == str(first.pid)):
        assert first.poll() is None and time.monotonic() < deadline, first.communicate()
        time.sleep(0.05)
    code, err = vtp(args, capsys)  # the same config on the same folder, while the first writes it
    stdout, stderr = first.communicate(timeout=300)
    assert code == 2 and error_line(err, "vtp data:") == (
        f"vtp data: {out} is being written by process {first.pid}: wait for it to finish, or write into another folder")
    assert first.returncode == 0, stderr
    assert not list(out.glob("*.tmp"))
    code, err = vtp(["data", "verify", out, "--quiet"], capsys)
    assert code == 0, err
    shards = {k: v for k, v in folder_sha(out).items() if k != ".vtp-lock"}  # the lock names its last holder
    assert vtp(args, capsys)[0] == 0  # once it is done, the folder is free again: all shards kept
    assert {k: v for k, v in folder_sha(out).items() if k != ".vtp-lock"} == shards


def test_a_second_vtp_fit_resuming_a_busy_run_is_refused_and_writes_nothing(fitted, tiny_data, tmp_path, capsys):
    run = tmp_path / "runs" / "proprio" / "version_0"  # the layout of `vtp fit` without --checkpoint.dirpath
    (run / "checkpoints").mkdir(parents=True)
    shutil.copyfile(fitted("proprio", tiny_data), run / "checkpoints" / "last.ckpt")
    args = ["fit", "--config", CONF / "proprio.yaml", "--data.init_args.root", tiny_data, "--trainer.max_epochs", "3",
            "--trainer.logger.init_args.save_dir", tmp_path / "runs", "--ckpt_path", run / "checkpoints" / "last.ckpt"]
    # as a first fit holds it while it trains (a lock's second holder in one process is refused too)
    with FolderLock(run):
        before = folder_sha(run)
        code, err = vtp(args, capsys)
        assert code == 2 and error_line(err, "vtp fit:") == (
            f"vtp fit: error: {run} is being written by process {os.getpid()}: wait for it to finish, or write "
            "into another folder")
        assert folder_sha(run) == before and not (tmp_path / "runs" / "proprio" / "version_1").exists()
    code, err = vtp(args, capsys)  # the run is free again: the fit resumes into the same folder
    assert code == 0, err
    assert (run / "config.yaml").is_file() and not (tmp_path / "runs" / "proprio" / "version_1").exists()


# --------------------------------------------------------------------------------------- 3. a full disk


@pytest.mark.parametrize("disk", ["tmpfs", "fsize"])
def test_vtp_data_on_a_full_disk_is_one_line_and_keeps_only_whole_shards(disk, small_disk, tmp_path, capsys):
    if disk == "tmpfs":
        out = small_disk(free=1_500_000) / "data"  # some shards fit, then the disk is full
        code, err = vtp(["data", "--config", TINY, "--out", out, "--quiet"], capsys)
    else:
        out = tmp_path / "data"
        done = vtp_limited(400_000, ["data", "--config", TINY, "--out", out, "--quiet"])  # a shard is 665600 bytes
        code, err = done.returncode, done.stderr
    assert code == 2
    line = error_line(err, "vtp data:")
    assert line.startswith(f"vtp data: cannot write {out}/") and ".tar: " in line, line
    assert "bytes needed" in line and line.endswith("nothing was left under that name"), line
    assert_shards_whole(out)
    if disk == "tmpfs":
        assert list(out.glob("*.tar")), "the shards that fit are kept"


@pytest.mark.parametrize("disk", ["tmpfs", "fsize"])
def test_vtp_fit_on_a_full_disk_leaves_no_truncated_checkpoint(disk, small_disk, tiny_data, tmp_path, capsys):
    data = folder_sha(tiny_data)
    if disk == "tmpfs":
        runs = small_disk(free=60_000) / "runs"  # the logs fit, a 108 kB checkpoint does not
        code, err = vtp(fit_args("proprio", tiny_data, runs), capsys)
    else:
        runs = tmp_path / "runs"
        done = vtp_limited(60_000, fit_args("proprio", tiny_data, runs))
        code, err = done.returncode, done.stderr
    assert code == 2
    line = error_line(err, "vtp fit:")
    assert line.startswith(f"vtp fit: error: cannot write {runs / 'checkpoints'}/"), line
    assert ".ckpt: " in line and "bytes needed" in line, line
    assert not (runs / "checkpoints").exists(), "no checkpoint, whole or half, under any name, nor the empty folder"
    assert folder_sha(tiny_data) == data


@pytest.mark.parametrize("disk", ["tmpfs", pytest.param("fsize", marks=pytest.mark.slow)])
@pytest.mark.parametrize("writer", ["predict", "export", "baselines", "analyze latent"])
def test_other_writers_on_a_full_disk_are_one_line(writer, disk, small_disk, checkpoint, tiny_data, tmp_path,
                                                   capsys):
    before, data = sha256(checkpoint), folder_sha(tiny_data)
    free, limit = {"predict": (3000, 4000), "export": (60_000, 100_000), "baselines": (4000, 5000),
                   "analyze latent": (8000, 10_000)}[writer]  # under the size of what each writes
    where = small_disk(free) if disk == "tmpfs" else tmp_path / "out"
    argv = {
        "predict": ["predict", "--config", CONF / "vision_prop.yaml", "--data.init_args.root", tiny_data,
                    "--ckpt_path", checkpoint, "--trainer.logger.init_args.save_dir", tmp_path / "runs",
                    "--predictions", where / "predictions.npz"],
        "export": ["export", "--ckpt_path", checkpoint, "--out", where / "model.onnx"],
        "baselines": ["baselines", "--data", tiny_data, "--out", where / "baselines"],
        "analyze latent": ["analyze", "latent", "--ckpt_path", checkpoint, "--out", where / "latent",
                           "--max_samples", "20", "--tsne_max_points", "10", "--no_progress"],
    }[writer]
    if disk == "tmpfs":
        code, err = vtp(argv, capsys)
    else:
        done = vtp_limited(limit, argv)
        code, err = done.returncode, done.stderr
    assert code == 2
    line = error_line(err, f"vtp {writer}:")
    assert f"cannot write {where}/" in line and "nothing was left under that name" in line, line
    assert_whole_or_absent(where)
    assert sha256(checkpoint) == before and folder_sha(tiny_data) == data


# --------------------------------------------------------------------------------------- 4. unreadable checkpoints


def damaged(kind: str, good: Path, folder: Path) -> Path:
    path = folder / f"{kind}.ckpt"
    content = {"empty": b"", "truncated": good.read_bytes()[: good.stat().st_size // 2],
               "json": b'{"state_dict": {}}'}[kind]
    path.write_bytes(content)
    return path


@pytest.mark.parametrize("kind", ["empty", "truncated", "json"])
def test_predictor_refuses_an_unreadable_checkpoint_in_one_line(kind, checkpoint, tmp_path):
    bad = damaged(kind, checkpoint, tmp_path)
    with pytest.raises(CheckpointError) as caught:
        Predictor.from_checkpoint(bad)
    message = str(caught.value)
    assert message.startswith(f"checkpoint {bad} cannot be read") and "\n" not in message


def test_every_verb_refuses_an_empty_checkpoint_in_one_line(checkpoint, tiny_data, tmp_path, capsys):
    data = folder_sha(tiny_data)
    lightning = ["--config", CONF / "proprio.yaml", "--data.init_args.root", tiny_data,
                 "--trainer.logger.init_args.save_dir", tmp_path / "runs"]
    verbs = {
        "export": ["--out", tmp_path / "m.onnx"],
        "validate": lightning, "test": lightning, "predict": lightning,
        "fit": [*lightning, "--checkpoint.dirpath", tmp_path / "ckpts"],
        "analyze latent": ["--out", tmp_path / "latent"],
        "analyze generative": ["--out", tmp_path / "generative"],
        "control": ["--task", task_yaml(tmp_path, "touch"), "--out", tmp_path / "control", "--quiet"],
    }
    for kind in ("empty", "truncated"):
        bad = damaged(kind, checkpoint, tmp_path)
        held = sha256(bad)
        for verb, extra in verbs.items():
            if kind == "truncated" and verb not in ("export", "test", "control"):
                continue
            code, err = vtp([*verb.split(), "--ckpt_path", bad, *extra], capsys)
            assert code == 2, (verb, err)
            line = error_line(err, f"vtp {verb}:")
            assert line.startswith(f"vtp {verb}: error: checkpoint {bad} cannot be read"), line
        assert sha256(bad) == held
    assert folder_sha(tiny_data) == data and not (tmp_path / "m.onnx").exists()


# --------------------------------------------------------------------------------------- 5, 6. merge


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """Two episodes of the reactive controller on the tiny data's scene, recorded by the real CLI."""
    folder = tmp_path_factory.mktemp("faults_record")
    assert main(["control", "--task", str(task_yaml(folder, "touch", episodes=2)), "--controllers", "reactive",
                 "--seed", "2", "--record", str(folder / "rec"), "--out", str(folder / "control"), "--quiet"]) == 0
    return folder / "rec"


def test_merge_refuses_a_recording_given_twice_or_already_merged(tiny_data, recording, tmp_path, capsys):
    data, rec = folder_sha(tiny_data), folder_sha(recording)
    out = tmp_path / "merged"
    code, err = vtp(["data", "merge", tiny_data, recording, recording, "--out", out], capsys)
    assert code == 2 and error_line(err, "vtp data merge:") == \
        f"vtp data merge: {recording} is named twice: each recording is merged once"
    copy = tmp_path / "copy"
    shutil.copytree(recording, copy)
    code, err = vtp(["data", "merge", tiny_data, recording, copy, "--out", out], capsys)
    assert code == 2
    assert error_line(err, "vtp data merge:").startswith(
        f"vtp data merge: {copy}'s episode 0 is already in {recording} (episode 0): a recording is merged once")
    assert not out.exists()

    assert vtp(["data", "merge", tiny_data, recording, "--out", out], capsys)[0] == 0
    merged = folder_sha(out)
    again = tmp_path / "again"
    code, err = vtp(["data", "merge", out, copy, "--out", again], capsys)
    assert code == 2
    assert error_line(err, "vtp data merge:").startswith(f"vtp data merge: {copy}'s episode 0 is already in {out} ")
    assert not again.exists() and folder_sha(out) == merged
    assert folder_sha(tiny_data) == data and folder_sha(recording) == rec


def test_a_refused_or_failed_merge_leaves_no_out(tiny_data, recording, tmp_path, capsys):
    data, rec = folder_sha(tiny_data), folder_sha(recording)
    code, err = vtp(["data", "merge", tiny_data, recording, "--out", tiny_data], capsys)
    assert code == 2 and "is the base dataset it reads" in error_line(err, "vtp data merge:")
    code, err = vtp(["data", "merge", tiny_data, recording, "--out", recording / "inside"], capsys)
    assert code == 2 and "is a recording it reads" in error_line(err, "vtp data merge:")

    broken = tmp_path / "broken"  # a recording whose shard was damaged after it was written: found mid-merge
    shutil.copytree(recording, broken)
    shard = next(broken.glob("train-*.tar"))
    content = bytearray(shard.read_bytes())
    content[len(content) // 2] ^= 0xFF
    shard.write_bytes(bytes(content))
    out = tmp_path / "merged"
    code, err = vtp(["data", "merge", tiny_data, broken, "--out", out], capsys)
    assert code == 2 and "is missing or not as recorded" in error_line(err, "vtp data merge:")
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["broken"]
    assert vtp(["data", "merge", tiny_data, recording, "--out", out], capsys)[0] == 0  # the rerun is not refused
    assert folder_sha(tiny_data) == data and folder_sha(recording) == rec


# --------------------------------------------------------------------------------------- 8. numeric flags

LIGHTNING_FLAGS = {"--data.init_args.batch_size": (0, -1), "--data.init_args.num_workers": (-1,),
                   "--trainer.max_epochs": (0, -2)}  # max_epochs -1 is Lightning's "no limit"
NUMERIC_FLAGS = {  # verb: (the arguments it needs, {flag: values out of range})
    "data": (["--config", TINY, "--out", "{tmp}/d", "--quiet"],
             {"--episodes": (0, -1), "--steps": (0, -1), "--workers": (0, -1), "--seed": (-1,)}),
    "data preview": (["--data", "{data}", "--out", "{tmp}/p.png"], {"--episode": (-1,), "--frames": (0, -1)}),
    "data floor": (["--data", "{data}", "--out", "{tmp}/f"],
                   {"--jitter": (0, -1), "--branches": (0, -1), "--every": (0, -1), "--episodes": (0, -1)}),
    "baselines": (["--data", "{data}", "--out", "{tmp}/b"],
                  {"--max_train": (0, -1), "--train_shards": (0, -1), "--seed": (-1,), "--boxes": (-1,)}),
    "analyze latent": (["--ckpt_path", "{ckpt}", "--out", "{tmp}/l"],
                       {"--max_samples": (-1,), "--perplexities": (0, -1), "--tsne_max_points": (0, -1),
                        "--tsne_iter": (0, -1), "--threads": (-1,), "--n_bins": (0, -1), "--batch_size": (0, -1),
                        "--seed": (-1,)}),
    "analyze generative": (["--ckpt_path", "{ckpt}", "--out", "{tmp}/g"],
                           {"--max_samples": (0, -1), "--seed": (-1,), "--horizon": (0, -1), "--grid": (0, -1),
                            "--example": (-1,), "--max_windows": (0, -1), "--repeats": (0, -1),
                            "--grad_samples": (0, -1), "--batch_size": (0, -1), "--threads": (-1,),
                            "--n_latent_samples": (0, -1), "--noise_scales": (-1,)}),
    "sweep": (["--config", "{tmp}/sweep.yaml"], {"--n_trials": (0, -1)}),
    "control": (["--task", "touch", "--out", "{tmp}/c", "--quiet"],
                {"--episodes": (0, -1), "--privileged_episodes": (-1,), "--max_steps": (0, -1), "--seed": (-1,),
                 "--force_uncertainty": (-1,), "--threads": (0, -1)}),
    **{verb: (["--config", CONF / "proprio.yaml", "--data.init_args.root", "{data}",
               "--trainer.logger.init_args.save_dir", "{tmp}/runs"], LIGHTNING_FLAGS)
       for verb in ("fit", "validate", "test", "predict")},
}  # vtp export, report, compare and data-curve take no numeric flag


@pytest.mark.parametrize("verb", list(NUMERIC_FLAGS))
def test_every_numeric_flag_out_of_range_is_one_line_before_any_work(verb, tiny_data, checkpoint, tmp_path, capsys):
    data, before = folder_sha(tiny_data), sha256(checkpoint)
    needs, flags = NUMERIC_FLAGS[verb]
    needs = [str(a).format(tmp=tmp_path, data=tiny_data, ckpt=checkpoint) for a in needs]
    for flag, values in flags.items():
        for value in values:
            code, err = vtp([*verb.split(), *needs, flag, value], capsys)
            assert code == 2, (flag, value, err)
            line = error_line(err, f"vtp {verb}:")
            assert str(value) in line and flag.lstrip("-").split(".")[-1] in line, line
    assert folder_sha(tiny_data) == data and sha256(checkpoint) == before
    assert not [p for p in tmp_path.iterdir() if p.name != checkpoint.name], "nothing written"


# --------------------------------------------------------------------------------------- Predictor's dtypes


def test_predictor_converts_float64_float16_and_lists_to_float32(checkpoint):
    predictor = Predictor.from_checkpoint(checkpoint)
    inputs = predictor.example_inputs(3, seed=0)
    expected = predictor.predict(**inputs)
    floats = [s.name for s in predictor.specs if s.dtype.kind == "f"]
    as64 = predictor.predict(**{k: v.astype(np.float64) if k in floats else v for k, v in inputs.items()})
    as_lists = predictor.predict(**{k: v.tolist() for k, v in inputs.items()})
    halves = {k: v.astype(np.float16) if k in floats else v for k, v in inputs.items()}
    as16 = predictor.predict(**halves)
    exact16 = predictor.predict(**{k: v.astype(np.float32) if k in floats else v for k, v in halves.items()})
    for name, value in expected.items():
        for got in (as64[name], as_lists[name], as16[name]):
            assert got.dtype == np.float32 and got.shape == value.shape
        np.testing.assert_array_equal(as64[name], value)  # float32 values carried in float64: the same numbers
        np.testing.assert_array_equal(as_lists[name], value)
        np.testing.assert_array_equal(as16[name], exact16[name])  # float16 is widened exactly
    assert "float16 exactly, float64" in Predictor.predict.__doc__
