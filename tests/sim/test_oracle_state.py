"""`vtp data --oracle_state`: the simulator's state at t as extra files of each sample, and nothing else changed."""

from __future__ import annotations

import json
import tarfile

import numpy as np
import pytest

from vtp.data.datamodule import ShardDataModule
from vtp.data.shard_reader import NpyDecoder, read_samples
from vtp.sim.config import SimConfig
from vtp.sim.oracle import BOX_FIELDS, BOXES_FILE, CONTACTS_FILE, FRICTION_FILE, ORACLE_FILES

from conftest import TINY, run_vtp


@pytest.fixture(scope="module")
def oracle_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("oracle") / "data"
    run_vtp(["data", "--config", str(TINY), "--oracle_state", "--out", str(out), "--quiet"])
    return out


def _members(shard) -> dict[str, bytes]:
    with tarfile.open(shard) as tar:
        return {m.name: tar.extractfile(m).read() for m in tar}


def test_without_the_flag_no_oracle_file_and_no_record(tiny_data):
    manifest = json.loads((tiny_data / "dataset.json").read_text())
    assert "oracle_state" not in manifest and "oracle_state" not in manifest["config"]
    assert "oracle_state" not in json.loads((tiny_data / ".parts" / "config.json").read_text())
    for shard in tiny_data.glob("*.tar"):
        assert not [name for name in _members(shard) if ".oracle_" in name]


def test_with_the_flag_the_files_are_there_and_the_rest_is_the_same_bytes(oracle_data, tiny_data):
    manifest = json.loads((oracle_data / "dataset.json").read_text())
    assert manifest["config"]["oracle_state"] is True
    assert set(manifest["oracle_state"]["files"]) == set(ORACLE_FILES)
    assert manifest["keys"] == json.loads((tiny_data / "dataset.json").read_text())["keys"]  # the readers' keys
    for shard in sorted(tiny_data.glob("*.tar")):
        plain, oracle = _members(shard), _members(oracle_data / shard.name)
        samples = {name.split(".", 1)[0] for name in plain}
        assert {f"{key}.{file}" for key in samples for file in ORACLE_FILES} == set(oracle) - set(plain)
        assert {name: data for name, data in oracle.items() if name in plain} == plain


def test_the_oracle_files_hold_the_scene(oracle_data):
    manifest = json.loads((oracle_data / "dataset.json").read_text())
    files, cfg = manifest["oracle_state"]["files"], SimConfig()
    npy, touching = NpyDecoder(), 0
    shards = [oracle_data / name for name in manifest["splits"]["train"]["shards"]]
    for shard in shards:
        for raw in read_samples(str(shard)):
            arrays = {name: np.array(npy(raw[name])) for name in ORACLE_FILES}
            for name, array in arrays.items():
                assert list(array.shape) == files[name]["shape"] and array.dtype == np.float32
            meta, boxes = json.loads(bytes(raw["meta.json"])), arrays[BOXES_FILE]
            assert boxes[:, 0].sum() == len(meta["boxes"])  # one present row per box, in meta.json's order
            for row, pose in zip(boxes, meta["box_poses"]):
                np.testing.assert_allclose(row[1:4], pose["position"], atol=1e-6)
            mass = BOX_FIELDS.index("mass")
            np.testing.assert_allclose(boxes[: len(meta["boxes"]), mass], [b["mass"] for b in meta["boxes"]], rtol=1e-6)
            assert np.abs(arrays[FRICTION_FILE][0]).max() <= cfg.finger.joint_friction * (1 + 1e-6)
            contacts = arrays[CONTACTS_FILE]
            assert (contacts[..., 3] >= 0).all()
            touching += int(contacts[..., 3].sum() > 0)
    assert touching > 0  # the tiny scene's finger touches something at some t


def test_the_readers_read_oracle_data_as_the_plain_data(oracle_data, tiny_data):
    batches = []
    for root in (tiny_data, oracle_data):
        dm = ShardDataModule(str(root), batch_size=8, num_workers=0, keys=["proprio", "force", "action", "next_force"])
        batches.append(next(iter(dm.split_loader("test"))))
    for key, value in batches[0].items():
        assert (value == batches[1][key]).all(), key
