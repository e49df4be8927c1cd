"""`vtp data import` and `vtp data export` through the real CLI: the tiny simulated dataset out as HDF5 and npz
and back in, byte for byte; robomimic's layout and a folder of npz episodes by the example mappings; bad
input refused in one line, exit 2, nothing left."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from vtp.core.schema import parse_sample_key
from vtp.data.shard_reader import NpyDecoder, read_samples

from conftest import REPO, TINY, fit_args, missing_in_ci, run_vtp, vtp_stderr

MAPPINGS = REPO / "configs" / "import"
TINY_SHARDS = ["--shard_size", "12", "--min_shards", "2"]  # tests/conf/data_tiny.yaml's
SAME_IN_MANIFEST = ("modalities", "keys", "key_format", "splits", "samples", "contact_share", "object_force_share",
                    "object_contact_share", "object_onset_share", "contact_threshold_N", "stats", "schema_version")


@pytest.fixture(scope="module")
def h5py():
    try:
        import h5py
    except ImportError:
        missing_in_ci("h5py is not installed (pip install '.[hdf5]')")
    return h5py


def stored(root: Path) -> dict[str, list[tuple[str, dict[str, bytes]]]]:
    """split -> (key, file -> its bytes) of every sample, in stored order."""
    manifest = json.loads((root / "dataset.json").read_text())
    return {split: [(raw["__key__"], {k: bytes(v) for k, v in raw.items() if not k.startswith("__")})
                    for shard in entry["shards"] for raw in read_samples(root / shard)]
            for split, entry in manifest["splits"].items()}


def manifest(root: Path) -> dict:
    return json.loads((root / "dataset.json").read_text())


def export_import(data: Path, folder: Path, format: str, mapping: Path = MAPPINGS / "vtp_sim.yaml") -> Path:
    source = folder / ("tiny.hdf5" if format == "hdf5" else "tiny_npz")
    if not source.exists():
        run_vtp(["data", "export", str(data), "--format", format, "--out", str(source), "--quiet"])
    out = folder / f"imported_{format}_{mapping.stem}"
    run_vtp(["data", "import", "--format", format, str(source), "--mapping", str(mapping), "--out", str(out),
             *TINY_SHARDS, "--quiet"])
    return out


@pytest.mark.parametrize("format", ["hdf5", "npz"])
def test_the_simulated_dataset_exported_and_imported_is_the_same(format, tiny_data, tmp_path, capsys, request):
    """Every sample of every split, every file of it (flow and meta.json included), the same bytes; dataset.json's
    layout, splits and statistics the same; `vtp data verify` passes on the import."""
    if format == "hdf5":
        request.getfixturevalue("h5py")
    out = export_import(tiny_data, tmp_path, format)
    assert stored(out) == stored(tiny_data)
    original, imported = manifest(tiny_data), manifest(out)
    assert {k: imported[k] for k in SAME_IN_MANIFEST} == {k: original[k] for k in SAME_IN_MANIFEST}
    assert imported["import"]["format"] == format and imported["control_hz"] == 10
    capsys.readouterr()
    run_vtp(["data", "verify", str(out), "--quiet"])
    assert "all 8 shards" in capsys.readouterr().out


def test_a_farneback_import_differs_in_the_flow_alone(tiny_data, tmp_path):
    mapping = yaml.safe_load((MAPPINGS / "vtp_sim.yaml").read_text()) | {"flow": "farneback"}
    (tmp_path / "farneback.yaml").write_text(yaml.safe_dump(mapping))
    out = export_import(tiny_data, tmp_path, "npz", tmp_path / "farneback.yaml")
    original, imported = stored(tiny_data), stored(out)
    differ = 0
    for split in original:
        assert [k for k, _ in imported[split]] == [k for k, _ in original[split]]
        for (_, a), (_, b) in zip(original[split], imported[split]):
            assert a.keys() == b.keys()
            assert {k: v for k, v in a.items() if k != "flow.npy"} == {k: v for k, v in b.items() if k != "flow.npy"}
            differ += a["flow.npy"] != b["flow.npy"]
    assert differ > 0
    stats, again = manifest(tiny_data)["stats"], manifest(out)["stats"]
    assert {k: v for k, v in stats.items() if k != "flow"} == {k: v for k, v in again.items() if k != "flow"}
    assert manifest(out)["flow_source"] == "farneback"


# Needs the other layer's plumbing of the layout (model, data module, normalisation) only as far as a fit of the
# simulator's own layout does: the import's dataset.json lacks `config`, `seed`, `simulator_revision`, `camera`.
def test_a_fit_on_the_import_scores_as_on_the_original(tiny_data, tmp_path):
    out = export_import(tiny_data, tmp_path, "npz")
    scores = []
    for name, data in (("original", tiny_data), ("imported", out)):
        run_vtp(fit_args("vision_prop", data, tmp_path / name, "--trainer.max_epochs", "1", "--test_after_fit", "true",
                         "--seed_everything", "0"))
        scores.append(json.loads(next((tmp_path / name).rglob("test_metrics.json")).read_text()))
    assert scores[0].keys() == scores[1].keys()
    for key, value in scores[0].items():
        assert scores[1][key] == pytest.approx(value, rel=1e-6, abs=1e-9), key


# ----------------------------------------------------------------------------------------- other robots' files


def robot_arrays(rng: np.random.Generator, steps: int, size: int) -> dict[str, np.ndarray]:
    """An arm of 7 joints (deg) and 2 gripper fingers (m), a camera of ``size`` pixels: states of T+1 steps."""
    joints = np.cumsum(rng.normal(0, 2, (steps + 1, 7)), 0)
    v, u = np.mgrid[0:size, 0:size]
    rgb = np.stack([np.stack([(u + 3 * t) % size * 2, (v + 2 * t) % size * 2, u * 0 + 90], -1)
                    for t in range(steps + 1)]).astype(np.uint8)
    return {"joints": joints, "gripper": rng.uniform(0, 0.04, (steps + 1, 2)), "rgb": rgb,
            "actions": rng.uniform(-1, 1, (steps, 7)), "skin": rng.gamma(1.0, 50.0, (steps + 1, 12))}


def test_a_robomimic_file_by_the_example_mapping(h5py, tmp_path, capsys):
    """robomimic's layout (obs, next_obs, actions, mask/train and mask/valid): the keys concatenated, the test
    split drawn from the training mask, the images resized to 64, the flow computed."""
    rng = np.random.default_rng(0)
    path, held = tmp_path / "image.hdf5", {}
    with h5py.File(path, "w") as f:
        for n in range(8):
            a = held[n] = robot_arrays(rng, 4 + n % 3, 84)
            demo = f.create_group(f"data/demo_{n}")
            for group, rows in (("obs", slice(0, -1)), ("next_obs", slice(1, None))):
                demo[f"{group}/robot0_joint_pos"] = np.deg2rad(a["joints"][rows])
                demo[f"{group}/robot0_gripper_qpos"] = a["gripper"][rows]
                demo[f"{group}/agentview_image"] = a["rgb"][rows]
            demo["actions"] = a["actions"]
        f["mask/train"] = np.array([f"demo_{n}" for n in range(6)], dtype="S")
        f["mask/valid"] = np.array([b"demo_6", b"demo_7"])
    out = tmp_path / "lift"
    run_vtp(["data", "import", "--format", "hdf5", str(path), "--mapping", str(MAPPINGS / "robomimic_example.yaml"),
             "--out", str(out), "--min_shards", "1", "--quiet"])
    assert "test drawn from its training episodes" in capsys.readouterr().out
    m = manifest(out)
    assert m["splits"]["val"]["episodes"] == [6, 7] and len(m["splits"]["test"]["episodes"]) == 1
    assert set(m["splits"]["train"]["episodes"]) | set(m["splits"]["test"]["episodes"]) == set(range(6))
    assert m["modalities"]["proprio"]["names"][6:] == ["robot0_joint_pos_6", "robot0_gripper_qpos_0",
                                                       "robot0_gripper_qpos_1"]
    assert "force" not in m["modalities"] and m["keys"]["flow.npy"]["shape"] == [64, 64, 2]
    decode = NpyDecoder()
    for split in ("train", "val", "test"):
        for key, sample in stored(out)[split]:
            e, t = parse_sample_key(key)
            want = np.concatenate([np.deg2rad(held[e]["joints"][t]), held[e]["gripper"][t]]).astype(np.float32)
            np.testing.assert_array_equal(decode(memoryview(sample["proprio.npy"])), want)
            assert decode(memoryview(sample["rgb.npy"])).shape == (64, 64, 3)
    run_vtp(["data", "verify", str(out), "--quiet"])


def write_npz_episodes(folder: Path, rng: np.random.Generator, n: int = 5, size: int = 32) -> dict[int, dict]:
    folder.mkdir()
    held = {}
    for e in range(n):
        a = robot_arrays(rng, 5, size)
        held[e] = {"joints": np.concatenate([a["joints"], a["gripper"][:, :1] * 100], 1), "skin": a["skin"],
                   "camera": a["rgb"], "command": np.deg2rad(a["actions"][:, :7]).repeat(2, 1)[:, :8]}
        np.savez(folder / f"episode_{e:06d}.npz", **held[e])
    return held


def test_npz_episodes_by_the_example_mapping_units_converted_and_a_lacking_one_skipped(tmp_path, capsys):
    rng = np.random.default_rng(1)
    held = write_npz_episodes(tmp_path / "episodes", rng, n=6)
    np.savez(tmp_path / "episodes" / "episode_000009.npz", **{k: v for k, v in held[0].items() if k != "skin"})
    out = tmp_path / "mine"
    run_vtp(["data", "import", "--format", "npz", str(tmp_path / "episodes"), "--mapping",
             str(MAPPINGS / "npz_example.yaml"), "--out", str(out), "--min_shards", "1", "--quiet"])
    assert "skipped 1 episode lacking a declared array: episode_000009.npz (skin)" in capsys.readouterr().out
    m = manifest(out)
    assert m["modalities"]["proprio"]["units"] == ["rad"] * 8 and m["modalities"]["commanded"] == list(range(8))
    assert m["import"]["skipped"][0]["episode"] == 9
    assert sorted(e for s in m["splits"].values() for e in s["episodes"]) == list(range(6))
    decode = NpyDecoder()
    for key, sample in stored(out)["train"]:
        e, t = parse_sample_key(key)
        np.testing.assert_allclose(decode(memoryview(sample["proprio.npy"])), np.deg2rad(held[e]["joints"][t]),
                                   rtol=1e-6)
        np.testing.assert_allclose(decode(memoryview(sample["next_force.npy"])), held[e]["skin"][t + 1] * 1e-3,
                                   rtol=1e-6)


# ----------------------------------------------------------------------------------------- bad input

BARE_MAPPING = {"proprio": {"key": "joints", "units": "deg"}, "action": {"key": "command", "units": "rad"},
                "force": {"key": "skin", "units": "mN"}, "split": "random", "min_shards": 1}


def _shape(held):
    held[2]["joints"] = held[2]["joints"][:, :5]


def _rgba(held):
    held[1]["camera"] = np.concatenate([held[1]["camera"], held[1]["camera"][..., :1]], -1)


def _missing(held):
    del held[1]["skin"]


def _nan(held):
    held[3]["skin"][4, 7] = np.nan


def _length(held):
    held[2]["command"] = held[2]["command"][:-2]


@pytest.mark.parametrize("spoil, mapping, message", [
    (_shape, {}, "episode_000002.npz: joints has 5 channels, the first episode's 8"),
    (_rgba, {"image": "camera"}, "episode 1: rgb has shape (5, 32, 32, 4), the layout wants (steps, H, W, 3) "
                                 "("),
    (_missing, {}, "episode_000001.npz: skin not found: episode 1 lacks what the mapping declares"),
    (_nan, {}, "episode 3, step 4: force holds nan (not finite)"),
    (_length, {}, "episode_000002.npz: joints has 6 rows, and the episode 3 transitions"),
    (None, {"force": {"key": "skin", "units": "lbf"}}, "force.units: unknown unit 'lbf'"),
    (None, {"image": "camera", "flow": {"key": "nowhere"}}, "nowhere not found: episode 0 lacks"),
])
def test_a_bad_import_is_one_line_exit_2_and_leaves_nothing(tmp_path, capsys, spoil, mapping, message):
    held = write_npz_episodes(tmp_path / "episodes", np.random.default_rng(2))
    if spoil is not None:
        spoil(held)
        for e, arrays in held.items():
            np.savez(tmp_path / "episodes" / f"episode_{e:06d}.npz", **arrays)
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(BARE_MAPPING | mapping))
    in_process = spoil is not None  # the unit error in a process of its own: the exit status a shell sees
    argv = ["data", "import", "--format", "npz", tmp_path / "episodes", "--mapping", tmp_path / "map.yaml", "--out",
            tmp_path / "out", "--quiet"]
    code, err = vtp_stderr([str(a) for a in argv], in_process, capsys)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("vtp data import: ") and message in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episodes", "map.yaml"]


def test_an_hdf5_without_robomimic_layout_and_outputs_over_inputs_are_refused(h5py, tiny_data, tmp_path, capsys):
    with h5py.File(tmp_path / "flat.hdf5", "w") as f:
        f["obs"] = np.zeros((3, 2))
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(BARE_MAPPING))
    base = ["data", "import", "--format", "hdf5", str(tmp_path / "flat.hdf5"), "--mapping", str(tmp_path / "map.yaml")]
    code, err = vtp_stderr([*base, "--out", str(tmp_path / "out")], True, capsys)
    assert code == 2 and "holds no 'data' group" in err
    code, err = vtp_stderr([*base, "--out", str(tmp_path), "--overwrite"], True, capsys)
    assert code == 2 and "is the data it reads, or lies inside or around it" in err
    code, err = vtp_stderr(["data", "export", str(tiny_data), "--format", "hdf5", "--out", str(tmp_path / "flat.hdf5"),
                            "--quiet"], True, capsys)
    assert code == 2 and "flat.hdf5 exists: pass --overwrite" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flat.hdf5", "map.yaml"]


def test_an_imported_dataset_is_neither_resumed_nor_merged_into(tiny_data, tmp_path, capsys):
    """`vtp data` and `vtp data merge` are the simulator's: an imported folder is refused by each, in one line."""
    imported = export_import(tiny_data, tmp_path, "npz")
    before = manifest(imported)
    code, err = vtp_stderr(["data", "--config", str(TINY), "--out", str(imported), "--quiet"], True, capsys)
    assert code == 2 and "written by vtp.data.DatasetWriter" in err and len(err.strip().splitlines()) == 1
    code, err = vtp_stderr(["data", "merge", str(imported), str(tmp_path / "rec"), "--out", str(tmp_path / "m")],
                           True, capsys)
    assert code == 2 and "was not simulated by `vtp data`" in err and len(err.strip().splitlines()) == 1
    assert manifest(imported) == before and not (tmp_path / "m").exists()
