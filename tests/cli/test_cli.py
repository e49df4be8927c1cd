"""The real `vtp` CLI on tiny configs and tiny real shards."""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
import webdataset as wds
import yaml

from vtp.cli import main
from vtp.core.cases import case_name

from conftest import CONF, REPO, fit_args, run_vtp, vtp_stderr


@pytest.mark.parametrize("config", ["proprio", "vision_prop", "vision_prop_flow"])
def test_each_paper_case_fits_validates_and_tests(config, tiny_data, tmp_path, capsys):
    run_vtp(fit_args(config, tiny_data, tmp_path, "--trainer.max_epochs", "1", "--test_after_fit", "true"))
    ckpt = tmp_path / "checkpoints" / "last.ckpt"
    assert ckpt.is_file()
    out = capsys.readouterr().out
    assert "persistence RMSE" in out and "| force | N |" in out
    metrics = json.loads(next(tmp_path.rglob("test_metrics.json")).read_text())
    for m in ("proprio", "force") + (("flow",) if config.endswith("flow") else ()):
        assert np.isfinite(metrics[f"test/rmse_{m}"]) and np.isfinite(metrics[f"test/baseline_rmse_{m}"])
    run_vtp(["validate", "--config", str(CONF / f"{config}.yaml"), "--data.init_args.root", str(tiny_data),
             "--trainer.logger.init_args.save_dir", str(tmp_path), "--ckpt_path", str(ckpt)])
    assert "val/rmse_force" in capsys.readouterr().out


def test_latent_size_is_overridable_and_fit_resumes_from_a_checkpoint(tiny_data, tmp_path):
    run_vtp(fit_args("proprio", tiny_data, tmp_path, "--model.init_args.network.latent_dim", "4",
                     "--trainer.max_epochs", "1"))
    ckpt = tmp_path / "checkpoints" / "last.ckpt"
    state = torch.load(ckpt, weights_only=False)
    assert state["hyper_parameters"]["network"]["latent_dim"] == 4 and state["epoch"] == 0
    run_vtp(fit_args("proprio", tiny_data, tmp_path, "--model.init_args.network.latent_dim", "4",
                     "--trainer.max_epochs", "2",
                     "--ckpt_path", str(ckpt)))
    assert torch.load(ckpt, weights_only=False)["epoch"] == 1


def test_print_config_shows_class_paths(capsys):
    with pytest.raises(SystemExit):
        main(["fit", "--config", str(REPO / "configs" / "vision_prop.yaml"), "--print_config"])
    printed = capsys.readouterr().out
    assert "class_path: vtp.model.PerceptionModule" in printed and "latent_dim: 64" in printed



def test_the_demo_config_is_the_recipe_on_a_budget(capsys):
    """configs/demo.yaml (`make demo`) read over vision_prop.yaml changes the budget only: the image encoder's
    channels, the epochs and the callbacks, with the recipe's inputs, heads and augmentations kept."""
    with pytest.raises(SystemExit):
        main(["fit", "--config", str(REPO / "configs" / "vision_prop.yaml"),
              "--config", str(REPO / "configs" / "demo.yaml"), "--print_config"])
    config = yaml.safe_load(capsys.readouterr().out)
    model = config["model"]["init_args"]
    assert model["network"]["cnn_channels"] == [8, 16, 32, 64] and config["trainer"]["max_epochs"] == 25
    assert model["network"]["inputs"] == ["vision", "proprio", "velocity"] and model["mirror"] == "auto"
    heads = model["network"]["heads"]
    assert heads["contact_weight"] == heads["distance_weight"] == "auto" and model["image_shift"] > 0
    callbacks = [c["class_path"].rsplit(".", 1)[-1] for c in config["trainer"]["callbacks"]]
    assert "LatentSpaceMonitor" not in callbacks and "EarlyStopping" in callbacks

def test_missing_data_folder_message(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "vtp.cli", *fit_args("proprio", tmp_path / "no_such_data", tmp_path)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "vtp fit: error: data folder" in proc.stderr and "no_such_data" in proc.stderr and "vtp data" in proc.stderr
    assert "Traceback" not in proc.stderr and "Union subtypes" not in proc.stderr  # jsonargparse's wrapping is gone


# The tests below run the CLI in this process (vtp_stderr): the one above shows the same exit and one line in a process


def test_unknown_modality_fails_clearly(tiny_data, tmp_path, capsys):
    code, err = vtp_stderr([*fit_args("proprio", tiny_data, tmp_path), "--model.init_args.network.inputs",
                            "[proprio, smell]"],
                           True, capsys)
    assert code == 2 and "unknown input modality 'smell'" in err and "Traceback" not in err


def test_wrong_config_key_fails_clearly(tiny_data, tmp_path, capsys):
    code, err = vtp_stderr([*fit_args("proprio", tiny_data, tmp_path), "--model.init_args.latent_dimm", "3"], True,
                           capsys)
    assert code != 0 and "latent_dimm" in err


def test_nan_loss_fails_with_a_clear_message(tiny_data, tmp_path, capsys):
    data = tmp_path / "nan_data"
    shutil.copytree(tiny_data, data)
    for shard in data.glob("train-*.tar"):
        samples = list(wds.tarfile_samples([{"url": str(shard)}]))
        with wds.TarWriter(str(shard)) as w:
            for s in samples:
                buf = io.BytesIO()
                np.save(buf, np.full(20, np.nan, dtype=np.float32))
                kept = {k: v for k, v in s.items() if not k.startswith("__")}
                w.write(kept | {"__key__": s["__key__"], "next_force.npy": buf.getvalue()})
    # read by two loader workers: the error comes back from a worker process, still one line naming the sample
    # past the shards' sha256 (test_integrity refuses them by it), to the reader's own check of each value
    code, err = vtp_stderr([*fit_args("proprio", data, tmp_path / "run"), "--data.init_args.num_workers", "2",
                            "--data.init_args.verify", "false"], True, capsys)
    assert code == 2 and "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("vtp fit: error: next_force.npy of sample ep") and "train-" in last and "nan" in last.lower()


@pytest.mark.slow
def test_ddp_ranks_read_disjoint_samples(tiny_data, tmp_path):
    audit = tmp_path / "audit"
    args = fit_args("proprio", tiny_data, tmp_path, "--trainer.strategy", "ddp", "--trainer.devices", "2",
                    "--trainer.max_epochs", "1", "--trainer.limit_val_batches", "1",
                    "--trainer.callbacks+=vtp.data.audit.SampleAudit", f"--trainer.callbacks.out_dir={audit}")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "vtp.cli", *args], capture_output=True, text=True, env=env,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ranks = [set(map(tuple, json.loads((audit / f"samples_rank{r}_epoch0.json").read_text()))) for r in (0, 1)]
    assert ranks[0] and ranks[1] and not ranks[0] & ranks[1]
    assert len(ranks[0]) == len(ranks[1])


def test_a_shard_cut_at_a_sample_boundary_stops_fit_in_one_line(tiny_data, tmp_path, capsys):
    data = tmp_path / "cut_data"
    shutil.copytree(tiny_data, data)
    shard = data / "val-000000.tar"
    samples = list(wds.tarfile_samples([{"url": str(shard)}]))
    with wds.TarWriter(str(shard)) as w:  # a valid tar with its last sample gone
        for s in samples[:-1]:
            w.write({k: v for k, v in s.items() if not k.startswith("__")} | {"__key__": s["__key__"]})
    # past the shards' sha256 (test_integrity refuses them by it), to the reader's count of each shard's samples
    code, err = vtp_stderr([*fit_args("proprio", data, tmp_path / "run"), "--data.init_args.verify", "false"], True,
                           capsys)
    assert code == 2 and "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("vtp fit: error: shard ") and "val-000000.tar" in last and "dataset.json says" in last


def test_the_contact_and_distance_heads_fit_and_test_through_the_cli(tiny_data, tmp_path):
    """vision_prop with both training heads: test_metrics.json holds the distance head's RMSE (m), the one its
    outputs give over the test split, and the contact scores of its probabilities."""
    from vtp.core.schema import OBJECT_DISTANCE_CLIP
    from vtp.data.datamodule import ShardDataModule
    from vtp.inference.loading import load_model

    run_vtp(fit_args("vision_prop", tiny_data, tmp_path, "--trainer.max_epochs", "1", "--test_after_fit", "true",
                     "--model.init_args.network.heads.contact_weight", "1.0",
                     "--model.init_args.network.heads.distance_weight", "1.0"))
    metrics = json.loads(next(tmp_path.rglob("test_metrics.json")).read_text())
    assert np.isfinite(metrics["test/contact_bce"]) and np.isfinite(metrics["test/distance_mse"])
    module = load_model(tmp_path / "checkpoints" / "last.ckpt").eval()
    data = ShardDataModule(root=str(tiny_data))
    keys = ["vision", "proprio", "velocity", "action", "object_distance"]
    with torch.no_grad():
        errors = [(module(b).distance - b["object_distance"]) * OBJECT_DISTANCE_CLIP
                  for b in data.split_loader("test", keys=keys, normalization=module.normalization())]
    expected = float(torch.cat(errors).square().mean().sqrt())
    assert metrics["test/rmse_object_distance"] == pytest.approx(expected, rel=1e-4)


def test_compare_tabulates_runs_and_their_seeds(tiny_data, tmp_path, capsys):
    """`vtp compare` on real run folders: the setting that differs, the test figures of each run, and with
    --seeds one row per setting with the mean ± std over its seeds."""
    runs = []
    for name, extra in (("a0", ["--seed_everything", "0"]), ("a1", ["--seed_everything", "1"]),
                        ("b0", ["--seed_everything", "0", "--model.init_args.network.latent_dim", "4"])):
        run_vtp(fit_args("proprio", tiny_data, tmp_path / name, "--trainer.max_epochs", "1", "--test_after_fit", "true",
                         *extra))
        runs.append(next((tmp_path / name).rglob("config.yaml")).parent)
    capsys.readouterr()
    assert main(["compare", *map(str, runs)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "latent_dim" in lines[0] and "seed_everything" in lines[0] and len(lines) == 5
    assert main(["compare", "--seeds", *map(str, runs), "--out", str(tmp_path / "table")]) == 0
    rows = json.loads((tmp_path / "table" / "compare.json").read_text())
    assert [len(r["runs"]) for r in rows] == [2, 1]
    forces = [json.loads((r / "test_metrics.json").read_text())["test/rmse_force"] for r in runs[:2]]
    assert rows[0]["test"]["test/rmse_force"] == pytest.approx(forces)
    mean, std = np.mean(forces), np.std(forces, ddof=1)
    assert f"{mean:.4f} ± {std:.4f}" in (tmp_path / "table" / "compare.md").read_text()
    trial = tmp_path / "sweep" / "trial_0007"  # a sweep's trial folder is named for the trial: the case goes first
    shutil.copytree(runs[2], trial)
    capsys.readouterr()
    assert main(["compare", "--seeds", str(trial)]) == 0
    network = yaml.safe_load((trial / "config.yaml").read_text())["model"]["init_args"]["network"]
    assert f"| {case_name(network['inputs'], network['outputs'])} (trial_0007) |" in capsys.readouterr().out
    assert main(["compare", str(tmp_path)]) == 2
    assert "not a `vtp fit` run folder" in capsys.readouterr().err
