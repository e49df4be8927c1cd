"""`vtp data-curve`: real tiny fits on part of the training shards and all of them, beside real baselines."""

from __future__ import annotations

import json
import math
import shutil

import pytest

from vtp.cli import main

from conftest import CONF, fit_args


def test_a_curve_of_fits_and_baselines(tiny_data, tmp_path, capsys):
    sizes = json.loads((tiny_data / "dataset.json").read_text())["splits"]["train"]["shard_sizes"]
    runs = tmp_path / "runs"
    for name, extra in (("part", ["--data.init_args.train_shards", "1"]), ("all", [])):
        assert main(fit_args("proprio", tiny_data, runs / name, "--trainer.max_epochs", "1",
                             "--test_after_fit", "true", *extra)) == 0
    assert main(["baselines", "--data", str(tiny_data), "--train_shards", "1", "--out", str(tmp_path / "b1")]) == 0
    capsys.readouterr()
    out = tmp_path / "curve"
    assert main(["data-curve", str(runs), str(tmp_path / "b1"), "--out", str(out)]) == 0
    written = json.loads((out / "data_curve.json").read_text())
    groups = written["curves"]
    vtp = sorted((g["n_train"], len(g["runs"])) for g in groups if g["model"].startswith("vtp "))
    assert vtp == [(sizes[0], 1), (sum(sizes), 1)]
    assert {g["model"] for g in groups if not g["model"].startswith("vtp ")} >= {"MLP (proprio, action)"}
    assert all(g["n_train"] == sizes[0] for g in groups if not g["model"].startswith("vtp "))
    assert f"| MLP (proprio, action) | {sizes[0]} | 1 |" in (out / "data_curve.md").read_text()
    assert (out / "data_curve.png").stat().st_size > 0
    # the change a doubling buys: proprio measured at two sizes has a slope, the baselines at one size none
    slopes = {s["model"]: s for s in written["per_doubling"]}
    assert set(slopes) == {g["model"] for g in groups if g["model"].startswith("vtp ")}
    (proprio,) = slopes.values()
    means = {g["n_train"]: g["mean"]["test/rmse_force"] for g in groups if g["model"].startswith("vtp ")}
    expected = (means[sum(sizes)] - means[sizes[0]]) / math.log2(sum(sizes) / sizes[0])  # two points: their chord
    assert proprio["per_doubling"]["test/rmse_force"]["slope"] == pytest.approx(expected)
    assert "What one doubling of the training samples buys" in (out / "data_curve.md").read_text()


def test_the_baselines_under_a_runs_folder_and_their_mirror_images(tiny_data, tmp_path, capsys):
    """`make data-curve`'s layout: the baselines in baselines-N and baselines_mirror-N beside the runs; fitted on
    the mirror images too, a row is its own model, at the samples' count (not their images')."""
    sizes = json.loads((tiny_data / "dataset.json").read_text())["splits"]["train"]["shard_sizes"]
    runs = tmp_path / "runs"
    for name, extra in (("baselines-1", []), ("baselines_mirror-1", ["--mirror"])):
        argv = ["baselines", "--data", str(tiny_data), "--train_shards", "1", "--out", str(runs / name), *extra]
        assert main(argv) == 0
    capsys.readouterr()
    assert main(["data-curve", str(runs), "--out", str(tmp_path / "curve")]) == 0
    groups = {g["model"]: g for g in json.loads((tmp_path / "curve" / "data_curve.json").read_text())["curves"]}
    assert {"MLP (proprio, action)", "MLP (proprio, action) + mirror"} <= set(groups)
    assert groups["MLP (proprio, action) + mirror"]["n_train"] == groups["MLP (proprio, action)"]["n_train"] == sizes[0]


def test_a_folder_with_neither_runs_nor_baselines_is_refused(tmp_path, capsys):
    assert main(["data-curve", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    assert "neither a tested `vtp fit` run" in capsys.readouterr().err


def test_a_checkpoint_tested_on_another_folder_counts_the_samples_it_was_fitted_on(tiny_data, tmp_path, capsys):
    """`make data-curve`'s cross tests: a fit of one data folder (on its first shard), `vtp test`ed on a second
    folder's test split, is a row of the second folder at the first's samples, saying where it was fitted."""
    sizes = json.loads((tiny_data / "dataset.json").read_text())["splits"]["train"]["shard_sizes"]
    other = tmp_path / "other"
    shutil.copytree(tiny_data, other)
    runs = tmp_path / "runs"
    assert main(fit_args("proprio", tiny_data, runs / "fit", "--trainer.max_epochs", "1",
                         "--data.init_args.train_shards", "1")) == 0
    (ckpt,) = (runs / "fit" / "checkpoints").glob("last*.ckpt")
    assert main(["test", "--config", str(CONF / "proprio.yaml"), "--ckpt_path", str(ckpt),
                 "--data.init_args.root", str(other), "--trainer.logger.init_args.save_dir", str(runs / "cross"),
                 "--trainer.logger.init_args.name", "proprio-from-tiny"]) == 0
    capsys.readouterr()
    out = tmp_path / "curve"
    assert main(["data-curve", str(runs / "cross"), "--out", str(out)]) == 0
    (group,) = json.loads((out / "data_curve.json").read_text())["curves"]
    assert (group["data"], group["trained_on"], group["n_train"]) == (str(other), str(tiny_data), sizes[0])
    table = (out / "data_curve.md").read_text()
    assert "| model | training samples | trained on | runs |" in table
    assert f"| vtp proprio | {sizes[0]} | {tiny_data} | 1 |" in table
