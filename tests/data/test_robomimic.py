"""robomimic's HDF5 both ways. `vtp data export --format hdf5` read by robomimic's own readers (robomimic 0.3.0,
the `robomimic` extra): its SequenceDataset with every obs key, over each split's mask, gives the samples of
the tiny simulated dataset; its get_env_metadata_from_dataset reads the environment's record, which
robomimic's train.py reads first. And `vtp data import` of robomimic's usual 84-pixel camera: stored at a size
the model takes, said in one line; a size it cannot take, or a mistyped key, refused in one line naming the fix."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli.test_faults import error_line, folder_sha, vtp

from vtp.core.schema import parse_sample_key
from vtp.data.shard_reader import NpyDecoder, read_samples

from conftest import fit_args, missing_in_ci, run_vtp

MASKS = {"train": "train", "valid": "val", "test": "test"}  # robomimic's mask -> vtp's split


@pytest.fixture(scope="module")
def exported(tiny_data, tmp_path_factory) -> Path:
    pytest.importorskip("h5py")
    path = tmp_path_factory.mktemp("robomimic") / "tiny.hdf5"
    run_vtp(["data", "export", str(tiny_data), "--format", "hdf5", "--out", str(path), "--quiet"])
    return path


def samples(root: Path, split: str) -> dict[int, dict[str, np.ndarray]]:
    """episode -> each file of its samples stacked in step order (``proprio`` [T, P], ...), from the shards."""
    manifest = json.loads((root / "dataset.json").read_text())
    decode, rows = NpyDecoder(), {}
    for shard in manifest["splits"][split]["shards"]:
        for sample in read_samples(root / shard):
            episode, step = parse_sample_key(sample["__key__"])
            for key, data in sample.items():
                if key.endswith(".npy"):
                    rows.setdefault(episode, {}).setdefault(key[:-4], {})[step] = np.array(decode(data))
    return {e: {k: np.stack([v[t] for t in sorted(v)]) for k, v in files.items()} for e, files in rows.items()}


def test_robomimic_sequence_dataset_reads_every_obs_key_of_the_export(exported, tiny_data):
    try:
        from robomimic.utils.dataset import SequenceDataset
    except ImportError as err:
        missing_in_ci(f"robomimic is not installed ({err}): pip install '.[robomimic]'")
    import h5py

    with h5py.File(exported, "r") as f:
        first = sorted(f["data"])[0]
        keys = sorted(f[f"data/{first}/obs"])
    assert keys == ["force", "object_distance", "object_force", "proprio", "rgb"]
    for mask, split in MASKS.items():
        data = SequenceDataset(str(exported), obs_keys=keys, dataset_keys=("actions", "rewards", "dones"),
                               filter_by_attribute=mask)
        held = samples(tiny_data, split)
        assert data.n_demos == len(held) and len(data) == sum(len(files["action"]) for files in held.values())
        assert set(data[0]["obs"]) == set(keys) == set(data[0]["next_obs"])
        for j, demo in enumerate(data.demos):
            trajectory, files = data.get_trajectory_at_index(j), held[int(demo.removeprefix("demo_"))]
            steps = len(files["action"])
            np.testing.assert_array_equal(trajectory["actions"], files["action"])
            np.testing.assert_array_equal(trajectory["rewards"], np.zeros(steps))
            np.testing.assert_array_equal(trajectory["dones"], np.arange(steps) == steps - 1)
            for key in keys:
                np.testing.assert_array_equal(trajectory["obs"][key], files[key])
                if key == "object_distance":  # recorded at t only: the next step's, none after the last
                    after = np.concatenate([files[key][1:], np.full_like(files[key][:1], np.nan)])
                    np.testing.assert_array_equal(trajectory["next_obs"][key], after)
                else:
                    np.testing.assert_array_equal(trajectory["next_obs"][key], files[f"next_{key}"])


def test_robomimic_reads_the_environment_record_of_the_export(exported, tiny_data):
    try:
        from robomimic.utils.file_utils import get_env_metadata_from_dataset
    except ImportError as err:  # its module imports robomimic's models, and with them torchvision, which PyPI has
        # for CUDA builds of torch only: beside the CPU torch of the test machine this test cannot run
        pytest.skip(f"robomimic's file_utils cannot be imported ({err}): it needs robomimic with torchvision")
    import h5py

    meta = get_env_metadata_from_dataset(str(exported))
    robot = json.loads((tiny_data / "dataset.json").read_text())["modalities"]["robot"]
    assert meta == {"env_name": f"vtp: {robot}", "type": 2, "env_kwargs": {}}
    with h5py.File(exported, "r") as f:
        total = sum(int(f["data"][demo].attrs["num_samples"]) for demo in f["data"])
        assert f["data"].attrs["total"] == total == 72


# ----------------------------------------------------------------------------------------- into vtp

CAMERA = {"proprio": {"key": "robot0_joint_pos", "units": "rad"}, "action": {"key": "actions", "units": "1"},
          "image": {"key": "agentview_image"}, "split": "random", "min_shards": 1}


def lift_file(path: Path) -> Path:
    """Three demos in robomimic's layout of its lift task: 7 joints and the 84x84 agent-view camera."""
    import h5py

    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        for n in range(3):
            f[f"data/demo_{n}/obs/robot0_joint_pos"] = rng.normal(0, 1, (7, 7))
            f[f"data/demo_{n}/obs/agentview_image"] = rng.integers(0, 256, (7, 84, 84, 3), dtype=np.uint8)
            f[f"data/demo_{n}/actions"] = rng.uniform(-1, 1, (6, 7))
    return path


def test_an_84_pixel_camera_is_stored_at_80_said_in_one_line(tmp_path, capsys):
    pytest.importorskip("h5py")
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(CAMERA))
    capsys.readouterr()
    run_vtp(["data", "import", "--format", "hdf5", str(lift_file(tmp_path / "image.hdf5")), "--mapping",
             str(tmp_path / "map.yaml"), "--out", str(tmp_path / "lift"), "--quiet"])
    assert capsys.readouterr().out.splitlines()[0] == (
        "camera images 84x84 resized to 80x80 (the encoder takes multiples of 16; set image.size in the mapping to "
        "choose)")
    assert json.loads((tmp_path / "lift" / "dataset.json").read_text())["keys"]["rgb.npy"]["shape"] == [80, 80, 3]


@pytest.mark.parametrize("mapping, says", [
    ({"image": {"key": "agentview_image", "size": 72}},
     "{mapping}: image.size: image size 72 is not a multiple of 16 (the image encoder's 4 strided layers each halve "
     "it): use 64 or 80"),
    ({"proprio": {"key": "robot0_joints_pos", "units": "rad"}},
     "{source}: data/demo_0/obs/robot0_joints_pos not found: episode 0 lacks what the mapping declares; it holds "
     "robot0_joint_pos, agentview_image (nearest first): correct the mapping's key, or set `missing: skip` to skip the "
     "episodes that lack it"),
    ({"action": {"key": "action", "units": "1"}},
     "{source}: data/demo_0/action not found: episode 0 lacks what the mapping declares; it holds actions (nearest "
     "first): correct the mapping's key, or set `missing: skip` to skip the episodes that lack it"),
], ids=["image-size", "obs-key", "action-key"])
def test_a_bad_camera_size_or_key_is_one_line_naming_the_fix(tmp_path, capsys, mapping, says):
    pytest.importorskip("h5py")
    source = lift_file(tmp_path / "image.hdf5")
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(CAMERA | mapping))
    before = folder_sha(tmp_path)
    code, err = vtp(["data", "import", "--format", "hdf5", source, "--mapping", tmp_path / "map.yaml", "--out",
                     tmp_path / "lift", "--quiet"], capsys)
    assert code == 2, err
    assert error_line(err, "vtp data import:") == "vtp data import: " + says.format(source=source,
                                                                                   mapping=tmp_path / "map.yaml")
    assert folder_sha(tmp_path) == before and not (tmp_path / "lift").exists()


def test_a_fit_on_84_pixel_images_names_the_sizes_the_model_takes(tmp_path, capsys):
    """Images the import would not store (written by DatasetWriter itself): `vtp fit` refuses them in one line
    that names the sizes to store instead, by the rule the import follows."""
    from vtp.core.layout import Channels, Layout
    from vtp.data import DatasetWriter

    layout = Layout(Channels.named("j", 7, "rad"), Channels.named("a", 7, "1"), image_size=84)
    rng = np.random.default_rng(0)
    with DatasetWriter(tmp_path / "lift", layout, shard_size=20, min_shards=1, progress=False) as writer:
        for _ in range(6):
            writer.add_episode({"proprio": rng.normal(0, 1, (7, 7)), "action": rng.uniform(-1, 1, (6, 7)),
                                "rgb": rng.integers(0, 256, (7, 84, 84, 3), dtype=np.uint8)})
    before = folder_sha(tmp_path)
    code, err = vtp(fit_args("vision_prop", tmp_path / "lift", tmp_path / "run", "--model.init_args.network.outputs",
                             "[proprio]"), capsys)
    assert code == 2, err
    assert error_line(err, "vtp fit:") == ("vtp fit: error: image size 84 is not a multiple of 16 (the image "
                                           "encoder's 4 strided layers each halve it): use 80 or 96")
    assert folder_sha(tmp_path) == before
