"""DatasetWriter: a robot of another layout's episodes into shards that the readers, `vtp data verify` and the
data module take; every array checked, a failure leaving nothing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vtp.core.layout import Channels, Layout, LayoutError, generic_layout
from vtp.core.schema import parse_sample_key
from vtp.data import DatasetWriter
from vtp.data.dataset_writer import EpisodeError
from vtp.data.episode_arrays import resize_image
from vtp.data.integrity import verify
from vtp.data.shard_reader import NpyDecoder, read_samples
from vtp.sim.flow import farneback_flow

JOINTS, TAXELS, SOURCE_SIZE, SIZE = 8, 12, 96, 64


def robot_layout(flow: bool = True) -> Layout:
    """An arm of 8 joints (rad) with a 12-taxel skin and a camera, stored at 64x64."""
    return Layout(Channels.named("j", JOINTS, "rad"), Channels.named("dj", JOINTS, "rad"),
                  Channels.named("taxel", TAXELS, "N"), SIZE, flow, commanded=tuple(range(JOINTS)), robot="test arm")


def frames(rng: np.random.Generator, n: int, size: int = SOURCE_SIZE) -> np.ndarray:
    """``n`` camera frames of a bright disc drifting across a gradient: something for the optical flow to see."""
    v, u = np.mgrid[0:size, 0:size]
    start, step = rng.uniform(0.3, 0.5, 2) * size, rng.uniform(1, 3, 2)
    out = []
    for t in range(n):
        cx, cy = start + t * step
        disc = ((u - cx) ** 2 + (v - cy) ** 2 < (size / 8) ** 2) * 180
        out.append(np.stack([u * 0.5 + disc, v * 0.5 + disc, np.full_like(u, 40)], -1).clip(0, 255))
    return np.asarray(out, np.uint8)


def episode(rng: np.random.Generator, steps: int) -> dict[str, np.ndarray]:
    """One episode of the test arm in the T+1 form: states of steps 0..T, actions of T transitions."""
    action = rng.normal(0, 0.05, (steps, JOINTS))
    proprio = np.concatenate([rng.normal(0, 0.3, (1, JOINTS)), action], 0).cumsum(0)
    force = np.where(rng.random((steps + 1, TAXELS)) < 0.3, rng.gamma(2.0, 0.5, (steps + 1, TAXELS)), 0.0)
    return {"proprio": proprio, "force": force, "rgb": frames(rng, steps + 1), "action": action}


def samples(root: Path) -> dict[str, list[dict]]:
    """split -> its samples in stored order, each file decoded (meta.json as a dict)."""
    manifest = json.loads((root / "dataset.json").read_text())
    decode, out = NpyDecoder(), {}
    for split, entry in manifest["splits"].items():
        out[split] = [{k: (json.loads(bytes(v)) if k.endswith(".json") else v if k.startswith("__") else
                           np.array(decode(v))) for k, v in raw.items()}
                      for shard in entry["shards"] for raw in read_samples(root / shard)]
    return out


def stored(root: Path) -> dict[str, list[tuple[str, dict[str, bytes]]]]:
    """split -> (key, file -> its bytes) of every sample, in stored order."""
    manifest = json.loads((root / "dataset.json").read_text())
    return {split: [(raw["__key__"], {k: bytes(v) for k, v in raw.items() if not k.startswith("__")})
                    for shard in entry["shards"] for raw in read_samples(root / shard)]
            for split, entry in manifest["splits"].items()}


def test_a_robot_of_its_own_layout_written_and_read_back(tmp_path):
    """8 joints, 12 taxels, 96x96 images resized to 64, flow by Farneback: every sample as given, in episode
    then step order within its split, dataset.json recording the layout, the shards whole."""
    rng = np.random.default_rng(0)
    given = {e: episode(rng, steps) for e, steps in zip(range(10, 16), (5, 7, 6, 4, 8, 5))}
    out = tmp_path / "arm"
    with DatasetWriter(out, robot_layout(), seed=1, shard_size=8, min_shards=1, flow="farneback",
                       source={"control_hz": 10}) as writer:
        for e, arrays in given.items():
            assert writer.add_episode(arrays, episode=e, meta={"operator": "test"}) == e
    manifest = json.loads((out / "dataset.json").read_text())
    assert Layout.from_json(manifest["modalities"]) == robot_layout()
    assert manifest["control_hz"] == 10 and manifest["flow_source"] == "farneback"
    assert manifest["samples"] == sum(len(a["action"]) for a in given.values())
    assert sorted(e for s in manifest["splits"].values() for e in s["episodes"]) == sorted(given)
    assert verify(out, progress=False)[1] == []
    assert not list(tmp_path.glob(".arm.*"))  # the temporary folder is gone
    for split, held in samples(out).items():
        keys = [parse_sample_key(s["__key__"]) for s in held]
        assert keys == sorted(keys) and {e for e, _ in keys} == set(manifest["splits"][split]["episodes"])
        for sample in held:
            e, t = parse_sample_key(sample["__key__"])
            arrays = given[e]
            assert sample["meta.json"] == {"episode": e, "step": t, "operator": "test"}
            np.testing.assert_array_equal(sample["proprio.npy"], arrays["proprio"][t].astype(np.float32))
            np.testing.assert_array_equal(sample["next_proprio.npy"], arrays["proprio"][t + 1].astype(np.float32))
            np.testing.assert_array_equal(sample["next_force.npy"], arrays["force"][t + 1].astype(np.float32))
            np.testing.assert_array_equal(sample["action.npy"], arrays["action"][t].astype(np.float32))
            rgb, nxt = (resize_image(arrays["rgb"][i], SIZE) for i in (t, t + 1))
            assert sample["rgb.npy"].shape == (SIZE, SIZE, 3) and sample["rgb.npy"].dtype == np.uint8
            np.testing.assert_array_equal(sample["rgb.npy"], rgb)
            np.testing.assert_array_equal(sample["flow.npy"], farneback_flow(rgb, nxt).astype(np.float16))
    assert any(np.abs(s["flow.npy"]).max() > 0.5 for s in samples(out)["train"])  # the disc's motion is seen


def test_the_data_module_reads_it(tmp_path):
    """ShardDataModule.split_loader over the written arm: standardised batches of its own sizes."""
    from vtp.data.datamodule import ShardDataModule

    rng = np.random.default_rng(1)
    with DatasetWriter(tmp_path / "arm", robot_layout(flow=False), min_shards=1) as writer:
        for _ in range(5):
            writer.add_episode(episode(rng, 6))
    dm = ShardDataModule(str(tmp_path / "arm"), batch_size=4, num_workers=0, keys=["vision", "proprio", "force",
                                                                                   "action", "next_proprio"])
    batches = list(dm.split_loader("train"))
    assert sum(len(b["proprio"]) for b in batches) == dm.samples("train") > 0
    assert batches[0]["proprio"].shape[1] == JOINTS and batches[0]["force"].shape[1] == TAXELS
    assert batches[0]["vision"].shape[1:] == (3, SIZE, SIZE)


def test_next_states_given_apart_are_the_same_samples(tmp_path):
    """``proprio`` [T] with ``next_proprio`` [T] (robomimic's next_obs) writes what the T+1 form writes."""
    rng = np.random.default_rng(2)
    given = [episode(rng, 5) for _ in range(3)]
    for name, form in (("plus_one", lambda a: a), ("apart", lambda a: {
            "action": a["action"], **{k: a[k][:-1] for k in ("proprio", "force", "rgb")},
            **{f"next_{k}": a[k][1:] for k in ("proprio", "force", "rgb")}})):
        with DatasetWriter(tmp_path / name, robot_layout(flow=False), min_shards=1) as writer:
            for arrays in given:
                writer.add_episode(form(arrays))
    assert stored(tmp_path / "plus_one") == stored(tmp_path / "apart")


def test_given_splits_win_and_a_robot_without_force_or_camera(tmp_path):
    """Each episode's split= as given; a layout of proprio and action alone writes those files alone."""
    rng = np.random.default_rng(3)
    layout = generic_layout(3, 2, None, None, False, units={"proprio": "m", "action": "m"})
    with DatasetWriter(tmp_path / "bare", layout, min_shards=1) as writer:
        for e, split in zip((7, 3, 5, 1), ("test", "train", "valid", "train")):
            writer.add_episode({"proprio": rng.normal(size=(5, 3)), "action": rng.normal(size=(4, 2))}, episode=e,
                               split=split)
    manifest = json.loads((tmp_path / "bare" / "dataset.json").read_text())
    assert {s: v["episodes"] for s, v in manifest["splits"].items()} == {"train": [1, 3], "val": [5], "test": [7]}
    assert set(manifest["keys"]) == {"proprio.npy", "next_proprio.npy", "action.npy"}
    assert set(samples(tmp_path / "bare")["train"][0]) == {"__key__", "__url__", "proprio.npy", "next_proprio.npy",
                                                            "action.npy", "meta.json"}


@pytest.mark.parametrize("change, message", [
    (lambda a: a.update(proprio=a["proprio"][:, :7]), r"episode 0: proprio has shape \(6, 7\), the layout wants"),
    (lambda a: a.pop("force"), "episode 0: no 'force' array"),
    (lambda a: a.update(forces=a["force"]), "episode 0: unknown array 'forces'"),
    (lambda a: a["force"].__setitem__((3, 2), np.nan), "episode 0, step 3: force holds nan"),
    (lambda a: a["proprio"].__setitem__((2, 0), 2e7), "episode 0, step 2: proprio holds 2e"),
    (lambda a: a.update(proprio=a["proprio"][:-1]), "episode 0: proprio has 5 steps and action 5 transitions"),
    (lambda a: a.update(rgb=a["rgb"].astype(np.float32)), "episode 0: rgb is float32; camera images are uint8"),
])
def test_a_bad_episode_is_refused_in_one_line_and_nothing_is_left(tmp_path, change, message):
    arrays = episode(np.random.default_rng(4), 5)
    change(arrays)
    with pytest.raises(EpisodeError, match=message) as caught:
        with DatasetWriter(tmp_path / "arm", robot_layout(flow=False)) as writer:
            writer.add_episode(arrays)
    assert "\n" not in str(caught.value)
    assert list(tmp_path.iterdir()) == []


def test_existing_outputs_and_impossible_settings_are_refused(tmp_path):
    rng = np.random.default_rng(5)
    out = tmp_path / "arm"

    def write(**kwargs):
        with DatasetWriter(out, robot_layout(flow=False), min_shards=1, **kwargs) as writer:
            for _ in range(3):
                writer.add_episode(episode(rng, 3))

    write()
    with pytest.raises(Exception, match="exists: pass --overwrite"):
        write()
    before = (out / "dataset.json").read_bytes()
    with pytest.raises(RuntimeError, match="boom"), DatasetWriter(out, robot_layout(False), overwrite=True) as w:
        w.add_episode(episode(rng, 3))
        raise RuntimeError("boom")
    assert (out / "dataset.json").read_bytes() == before  # a failed overwrite leaves the old dataset as it was
    write(overwrite=True)
    assert (out / "dataset.json").read_bytes() != before
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("mine")
    with pytest.raises(Exception, match="not a vtp dataset"):
        DatasetWriter(tmp_path / "notes", robot_layout(flow=False), overwrite=True)
    with pytest.raises(LayoutError, match="holds flow"):
        DatasetWriter(tmp_path / "x", robot_layout(flow=True), flow="none")
    with pytest.raises(Exception, match="the test split would hold no episode"):
        with DatasetWriter(tmp_path / "two", robot_layout(flow=False)) as writer:
            writer.add_episode(episode(rng, 3), split="train")
            writer.add_episode(episode(rng, 3), split="val")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm", "notes"]
