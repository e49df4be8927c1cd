"""`vtp baselines` on the tiny real shards, and its rows beside a model in `vtp fit --test_after_fit true`."""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import shutil

import numpy as np
import optuna
import pytest
import webdataset as wds

from vtp.cli import main
from vtp.core.filenames import BASELINES, BASELINES_TABLE
from vtp.data.datamodule import ShardDataModule
from vtp.data.mirror import signed
from vtp.evaluation.against_baselines import gap_lines, gap_shares, no_partner
from vtp.evaluation.against_baselines import test_comparison as compare_with_baselines
from vtp.evaluation.baseline_features import BOX_FEATURES, box_features, read_split, with_mirror_images
from vtp.sim.layout import FINGER
from vtp.sim.layout import Q1_INDEX as Q1
from vtp.study.report import baselines_section, study_data_root

from conftest import assert_matches, fit_args, reference_metrics, run_vtp

# (label, features) of each row: the blind and privileged ones twice, without and with velocity
LABELS = [("persistence (s_t+1 = s_t)", "–"), ("mean training force", "–"), ("Ridge", "proprio, action"),
          ("MLP (256, 256)", "proprio, action"), ("privileged MLP (256, 256)", "proprio, action, box state"),
          ("MLP (256, 256)", "proprio, velocity, action"),
          ("privileged MLP (256, 256)", "proprio, velocity, action, box state"),
          ("HistGradientBoosting contact (blind)", "proprio, action"),
          ("HistGradientBoosting contact (privileged)", "proprio, action, box state"),
          ("HistGradientBoosting contact (blind)", "proprio, velocity, action"),
          ("HistGradientBoosting contact (privileged)", "proprio, velocity, action, box state")]
SCHEMA2 = ("object_force.npy", "next_object_force.npy", "object_distance.npy")


@pytest.fixture(scope="module")
def baselines_of_tiny(tiny_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("baselines")
    assert main(["baselines", "--data", str(tiny_data), "--out", str(out)]) == 0
    return out


def partnerless_copy(src, dest):
    """The tiny data as those of a robot whose data do not split the force by contact partner (an imported
    robot's): the partner keys gone from the shards, from dataset.json and from its layout."""
    shutil.copytree(src, dest)
    for shard in dest.glob("*.tar"):
        samples = list(wds.tarfile_samples([{"url": str(shard)}]))
        with wds.TarWriter(str(shard)) as w:
            for s in samples:
                kept = {k: v for k, v in s.items() if not k.startswith("__") and k not in SCHEMA2}
                w.write(kept | {"__key__": s["__key__"]})
    manifest = json.loads((dest / "dataset.json").read_text())
    manifest["keys"] = {k: v for k, v in manifest["keys"].items() if k not in SCHEMA2}
    manifest["modalities"]["partner"] = False
    for split in manifest["splits"].values():  # the rewritten shards' checksums
        split["shard_sha256"] = [hashlib.sha256((dest / name).read_bytes()).hexdigest() for name in split["shards"]]
    (dest / "dataset.json").write_text(json.dumps(manifest))
    return dest


def test_baselines_write_json_and_markdown_with_every_row(baselines_of_tiny, tiny_data):
    result = json.loads((baselines_of_tiny / "baselines.json").read_text())
    md = (baselines_of_tiny / "baselines.md").read_text()
    assert [(m["label"], m["features"]) for m in result["models"].values()] == LABELS
    dm = ShardDataModule(str(tiny_data), num_workers=0)
    assert result["n_test"] == dm.samples("test") and result["n_train"] == dm.samples("train")
    partner = "object_force.npy" in dm.manifest["keys"]
    assert result["partner"] == partner
    for name, spec in result["models"].items():
        m = spec["metrics"]
        assert math.isfinite(m["contact_f1"]) and 0 <= m["contact_f1"] <= 1, name
        if spec["kind"] == "regressor":
            assert math.isfinite(m["rmse_force"]) and ("force_rmse_object" in m) == (partner and m["n_object"] > 0)
    assert all(f"| {label} | {features} |" in md for label, features in LABELS)
    assert ("Per-partner metrics are absent" in md) != partner
    # the numbers are the model's metric code on the shards: persistence against a numpy reference
    test = read_split(dm, "test")
    persistence = result["models"]["persistence"]["metrics"]
    rmse = float(np.sqrt(np.mean((test["force"] - test["next_force"]) ** 2)))
    assert persistence["rmse_force"] == pytest.approx(rmse)
    reference = reference_metrics(test["force"], test["force"], test["next_force"], test.get("object_force"),
                                  test.get("next_object_force"))
    assert_matches({k: v for k, v in persistence.items() if k in reference}, reference)


def test_data_without_the_partner_split_and_max_train(tiny_data, tmp_path, capsys):
    data = partnerless_copy(tiny_data, tmp_path / "partnerless")
    assert main(["baselines", "--data", str(data), "--max_train", "30"]) == 0
    out = capsys.readouterr().out
    fitted = re.findall(r"^  \[\d+/\d+\] ", out, flags=re.M)
    assert len(fitted) == len(LABELS) and "30 of 48 training samples" in out  # one line per model fitted
    result = json.loads((data / "baselines.json").read_text())
    assert result["n_train"] == 30 and not result["partner"]
    assert not any(k.endswith(("_object", "_ground")) for m in result["models"].values() for k in m["metrics"])
    assert "object_distance" not in " ".join(result["features"]["privileged"])
    assert no_partner(result) in (data / "baselines.md").read_text()
    assert "the data do not split the force by contact partner" in no_partner(result)
    first = json.loads((data / "dataset.json").read_text())["splits"]["train"]["shard_sizes"][0]
    assert main(["baselines", "--data", str(data), "--train_shards", "1", "--out", str(tmp_path / "first")]) == 0
    result = json.loads((tmp_path / "first" / "baselines.json").read_text())
    assert result["n_train"] == result["n_train_total"] == first and result["train_shards"] == 1
    assert "(the first 1 shards)" in (tmp_path / "first" / "baselines.md").read_text()
    assert main(["baselines", "--data", str(tmp_path / "nowhere")]) == 2
    assert main(["baselines", "--data", str(data), "--train_shards", "99"]) == 2


def test_data_without_the_box_state_get_no_privileged_baselines(tiny_data, tmp_path, capsys):
    """A robot other than our simulator's: no boxes in meta.json. The blind baselines are fitted, the privileged
    ones skipped with the reason printed, and a vision model's comparison gives no gap share."""
    data = tmp_path / "boxless"
    shutil.copytree(tiny_data, data)
    for shard in data.glob("*.tar"):
        samples = list(wds.tarfile_samples([{"url": str(shard)}]))
        with wds.TarWriter(str(shard)) as w:
            for s in samples:
                meta = {k: v for k, v in json.loads(s["meta.json"]).items() if k not in ("boxes", "box_poses")}
                w.write({k: v for k, v in s.items() if not k.startswith("__") and k != "meta.json"}
                        | {"__key__": s["__key__"], "meta.json": json.dumps(meta).encode()})
    assert main(["baselines", "--data", str(data)]) == 0
    out = capsys.readouterr().out
    assert "vtp baselines: no privileged baselines: the samples' meta.json lists no boxes" in out
    result = json.loads((data / "baselines.json").read_text())
    assert [(m["label"], m["features"]) for m in result["models"].values()] == [
        row for row in LABELS if "box state" not in row[1]]
    assert result["privileged_skipped"] and result["features"]["privileged"] == [] and "gap" not in result
    assert "No privileged baselines: the samples' meta.json lists no boxes" in (data / "baselines.md").read_text()
    model = {f"test/{k}": v for k, v in result["models"]["mlp"]["metrics"].items()}
    text, derived = compare_with_baselines(model, data, ["vision", "proprio"])
    assert "| MLP (256, 256) | proprio, action |" in text and "gap" not in text and derived == {}


def test_fit_prints_the_baseline_rows_and_the_gap_share(baselines_of_tiny, tiny_data, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(tiny_data, data)
    for name in (BASELINES, BASELINES_TABLE):  # where `vtp baselines --data DATA` writes them (test_schema1_data_...)
        shutil.copy(baselines_of_tiny / name, data / name)
    run_vtp(fit_args("vision_prop", data, tmp_path / "run", "--trainer.max_epochs", "1", "--test_after_fit", "true"))
    out = capsys.readouterr().out
    for label, features in LABELS:
        assert f"| {label} | {features} |" in out
    assert "| **this model** | vision, proprio, action |" in out and "persistence RMSE" in out
    assert "blind → privileged gap" in out
    assert "This model's RMSE against the best baselines" in out and "- next force: " in out
    # the k-step rollouts, the rolled-out MLPs' rows beside the model's at each k (vtp.evaluation.rollout_metrics)
    assert "| **this model** | 8 | 5 | " in out and "| MLP (256, 256) [proprio, velocity, action] | 8 | 5 | " in out
    metrics = json.loads(next((tmp_path / "run").rglob("test_metrics.json")).read_text())
    for key in ("test/force_rmse_sustained", "test/contact_f1_onset", "test/contact_precision", "test/n_onset"):
        assert key in metrics and math.isfinite(metrics[key])


def test_the_comparison_says_in_words_where_the_model_stands(baselines_of_tiny):
    """The lines after the tables: each RMSE in % of the best blind and privileged baselines, and a gap share
    only where the privileged baseline is ahead of the blind one by more than noise."""
    baselines = json.loads((baselines_of_tiny / "baselines.json").read_text())
    models = baselines["models"]

    def best(key, privileged):
        return min(((m["metrics"][key], n) for n, m in models.items() if m["kind"] == "regressor"
                    and ("privileged" in n) == privileged and m["metrics"].get(key) is not None))

    (force, force_name), (proprio, _) = best("rmse_force", False), best("rmse_proprio_m", False)
    model = dict(models["persistence"]["metrics"], rmse_force=0.9 * force, rmse_proprio_m=1.05 * proprio)
    text, _ = compare_with_baselines({f"test/{k}": v for k, v in model.items()}, baselines_of_tiny,
                                     ["vision", "proprio"])
    spec = models[force_name]
    named = spec["label"] if spec["features"] == "–" else f"{spec['label']} on {spec['features']}"
    assert f"- next force: {0.9 * force:.4f} N, 10.0% below the best blind baseline ({named}: {force:.4f} N)" in text
    assert "- next proprio angle: " in text
    assert f"- next proprio position: {1.05 * proprio:.4f} m, 5.0% above the best blind baseline (" in text
    assert "below the best privileged one (" in text or "above the best privileged one (" in text

    blind, privileged = baselines["gap"]["force_rmse"]
    value = models[blind]["metrics"]["rmse_force"]
    for lead, share in ((-0.2, None), (0.005, None), (0.2, "50% of the way from the blind to the privileged baseline")):
        changed = copy.deepcopy(baselines)
        changed["models"][privileged]["metrics"]["rmse_force"] = (1 - lead) * value
        ours = {"rmse_force": (1 - lead / 2) * value}
        shares = gap_shares(changed, ours)
        line = next(x for x in gap_lines(shares, changed) if x.startswith("- next-force RMSE:"))
        if share is None:  # a privileged baseline behind or barely ahead: no percentage, and why
            assert shares["force_rmse"]["share"] is None and "no share: the box state does not help" in line
            assert not re.search(r"\d+% (of the way|beyond|behind)", line)
        else:
            assert shares["force_rmse"]["share"] == pytest.approx(0.5) and share in line


def test_report_shows_the_baselines_of_the_study_data(baselines_of_tiny):
    study = optuna.create_study()
    study.set_user_attr("fixed", {"data.init_args.root": str(baselines_of_tiny)})
    root = study_data_root(study, [])
    section = "\n".join(baselines_section(root))
    assert all(f"| {label} | {features} |" in section for label, features in LABELS)
    assert "## Baselines on the test split" in section
    assert baselines_section(None) == [] and baselines_section(baselines_of_tiny / "nothing") == []


def test_report_puts_each_case_beside_the_baselines(baselines_of_tiny, tmp_path):
    from vtp.study.case_table import beside_markdown, case_cells

    rows = []
    for seed, force in enumerate((0.20, 0.22)):
        run = tmp_path / f"trial_{seed}"
        run.mkdir()
        (run / "test_metrics.json").write_text(json.dumps({"test/rmse_force": force, "test/rmse_proprio": 0.03}))
        rows.append({"case": "proprio", "latent_dim": 64, "run_dir": str(run), "seconds": 60.0 * (seed + 1)})
    cells = case_cells(rows)
    assert cells[0]["n"] == 2 and cells[0]["minutes"] == pytest.approx(1.5)
    assert cells[0]["test/rmse_force"] == pytest.approx((0.21, float(np.std([0.20, 0.22], ddof=1))))
    table = beside_markdown(cells, json.loads((baselines_of_tiny / "baselines.json").read_text()))
    assert "| vtp proprio (only proprioception), latent 64 | 2 | 1.5 | 0.0300 ± 0.0000 | 0.2100 ± 0.0141 |" in table
    assert "| MLP (256, 256) (proprio, velocity, action) |" in table


def test_mirror_fits_on_the_training_samples_and_their_mirror_images(tiny_data, tmp_path):
    train = read_split(ShardDataModule(tiny_data, num_workers=0), "train")
    both = with_mirror_images(train, FINGER)
    n = len(train["meta"])
    assert len(both["meta"]) == 2 * n and both["proprio"].shape == (2 * n, 23)
    np.testing.assert_array_equal(both["proprio"][n:], train["proprio"] * signed(FINGER)["proprio"])
    np.testing.assert_array_equal(both["velocity"][n:], train["velocity"] * signed(FINGER)["proprio"])
    np.testing.assert_array_equal(both["next_force"][n:], train["next_force"])
    # the privileged features of a mirror image: the nearest box on the other side, its yaw mirrored, all else kept
    plain = box_features(train["meta"], train["proprio"][:, Q1], 1)
    mirrored = box_features(both["meta"][n:], both["proprio"][n:, Q1], 1)
    odd = [BOX_FEATURES.index("sin_dangle"), BOX_FEATURES.index("sin_4yaw")]
    even = [i for i in range(len(BOX_FEATURES)) if i not in odd]
    np.testing.assert_allclose(mirrored[:, odd], -plain[:, odd], atol=1e-5)
    np.testing.assert_allclose(mirrored[:, even], plain[:, even], atol=1e-5)

    assert main(["baselines", "--data", str(tiny_data), "--mirror", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "baselines.json").read_text())
    assert result["mirror"] and result["n_train"] == 2 * n and result["n_train_total"] == n
    text = (tmp_path / "baselines.md").read_text()
    assert f"Fitted on {n} of the {n} training samples and their mirror images" in text
