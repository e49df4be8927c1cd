"""The contact partner (schema 2): object vs ground force, the distance to the boxes, the manifest's shares,
and schema-1 datasets, which are refused in one line."""

from __future__ import annotations

import hashlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
import webdataset as wds

from vtp.core.schema import ADDED_IN_VERSION, CONTACT_THRESHOLD_N, OBJECT_DISTANCE_CLIP
from vtp.data.stats import SampleStats
from vtp.sim.config import SimConfig
from vtp.sim.episode import Simulation

from conftest import fit_args, one_box_scene, vtp_stderr

NEW_KEYS = ADDED_IN_VERSION[2]
SHARES = ("object_force_share", "object_contact_share", "object_onset_share")


def hold(sim: Simulation, q, seconds: float) -> None:
    sim.robot.command(np.asarray(q, dtype=float), duration=1.0)
    for _ in range(int(seconds * sim.cfg.log_hz)):
        sim.step_forces(sim.cfg.substeps)


def links_touching(sim: Simulation, body: int) -> set[int]:
    first = sim.robot.finger_joints[0]
    return {c[3] - first for c in pb.getContactPoints(bodyA=sim.robot.uid, bodyB=body, physicsClientId=sim.client)}


def read_shards(root: Path) -> list[dict]:
    samples = []
    for shard in sorted(root.glob("*.tar")):
        for raw in wds.tarfile_samples([{"url": str(shard)}]):
            samples.append({k: np.load(io.BytesIO(v)) for k, v in raw.items() if k.endswith(".npy")})
    return samples


def check_split(s: dict) -> None:
    total, obj, dist = s["force.npy"], s["object_force.npy"], s["object_distance.npy"]
    assert np.all(obj >= 0) and np.all(obj <= total)
    assert np.all(total - obj >= -1e-6)  # the ground's part
    assert np.all(s["next_object_force.npy"] <= s["next_force.npy"])
    assert np.all((dist >= 0) & (dist <= OBJECT_DISTANCE_CLIP))


def test_finger_on_a_box_splits_force_to_the_box_and_reads_zero_distance():
    sim, box, angle, touch, radius = one_box_scene()
    hold(sim, (angle, touch + 0.05, radius), seconds=2)  # above the box: nothing near
    far = sim.object_distance()
    assert np.all(far > 0.04) and far.dtype == np.float32 and far.shape == (20,)
    hold(sim, (angle, touch - 0.03, radius), seconds=1.5)  # press down onto it
    total, obj = sim.step_forces(sim.cfg.substeps)
    on_box, on_ground = links_touching(sim, box.uid), links_touching(sim, sim.ground)
    assert on_box and obj.sum() > 0.1
    only_box = sorted(on_box - on_ground)
    assert only_box and np.allclose(obj[only_box], total[only_box])
    dist = sim.object_distance()
    assert np.all(dist[sorted(on_box)] < 1e-3)  # touching: ~0 (a penetration reads 0, never negative)
    assert np.all((dist >= 0) & (dist <= OBJECT_DISTANCE_CLIP))
    sim.close()


def test_finger_on_the_ground_has_no_object_force_and_reads_the_clip():
    cfg = SimConfig()
    cfg.boxes.count = (0, 0)
    sim = Simulation(cfg)
    sim.reset(np.random.default_rng(0))
    q1, q2, q3 = cfg.arm.initial
    hold(sim, (q1, q2 - sim.robot.tip_position()[2] - 0.04, q3), seconds=1.5)
    total, obj = sim.step_forces(cfg.substeps)
    assert total.sum() > 0.1 and np.all(obj == 0)
    assert np.all(sim.object_distance() == np.float32(OBJECT_DISTANCE_CLIP))
    sim.close()


def test_episode_split_sums_to_the_total_and_meets_the_boxes():
    sim = Simulation(SimConfig())
    samples = list(sim.episode(seed=0, episode=1, steps=60))
    sim.close()
    for s in samples:
        check_split(s)
    assert np.array_equal(samples[0]["next_object_force.npy"], samples[1]["object_force.npy"])
    assert any(s["object_force.npy"].max() > CONTACT_THRESHOLD_N for s in samples)
    assert any(s["object_distance.npy"].min() < OBJECT_DISTANCE_CLIP for s in samples)


def test_manifest_shares_lie_in_unit_interval_and_match_the_shards(tiny_data):
    m = json.loads((tiny_data / "dataset.json").read_text())
    assert m["schema_version"] == 2 and all(k in m["keys"] for k in NEW_KEYS)
    for where in [m, *m["splits"].values()]:
        for k in SHARES:
            assert 0 <= where[k] <= 1, k
        assert where["object_contact_share"] <= where["contact_share"]
    samples = read_shards(tiny_data)
    assert len(samples) == m["samples"]
    stats = SampleStats()
    for s in samples:
        check_split(s)
        stats.add(s)
    assert stats.shares() == pytest.approx({k: m[k] for k in SHARES})
    assert stats.object_contacts == sum(bool((s["object_force.npy"] > CONTACT_THRESHOLD_N).any()) for s in samples)


def write_v1_copy(src: Path, dst: Path) -> None:
    """The tiny dataset as schema 1 wrote it: no partner keys in the shards or the manifest."""
    shutil.copytree(src, dst)
    for shard in dst.glob("*.tar"):
        samples = list(wds.tarfile_samples([{"url": str(shard)}]))
        with wds.TarWriter(str(shard), mtime=0) as w:
            for s in samples:
                kept = {k: v for k, v in s.items() if not k.startswith("__") and k not in NEW_KEYS}
                w.write(kept | {"__key__": s["__key__"]})
    m = json.loads((dst / "dataset.json").read_text())
    m["schema_version"] = 1
    for split in m["splits"].values():  # the rewritten shards' checksums, where this vtp records them
        if "shard_sha256" in split:
            split["shard_sha256"] = [hashlib.sha256((dst / name).read_bytes()).hexdigest() for name in split["shards"]]
    for k in NEW_KEYS:
        m["keys"].pop(k)
    for where in [m, *m["splits"].values()]:
        for k in SHARES:
            where.pop(k)
    (dst / "dataset.json").write_text(json.dumps(m))


def test_a_schema_1_dataset_is_refused_in_one_line_that_says_to_regenerate_it(tiny_data, tmp_path, capsys):
    v1 = tmp_path / "v1"
    write_v1_copy(tiny_data, v1)
    assert not any(k in s for s in read_shards(v1) for k in NEW_KEYS)
    before = {f.name: f.read_bytes() for f in v1.iterdir() if f.is_file()}
    for argv in (fit_args("proprio", v1, tmp_path / "run"), ["data", "upgrade", str(v1)]):
        code, err = vtp_stderr(argv, True, capsys)
        line = (err.strip().splitlines() or [f"exit {code}, nothing on stderr"])[-1]
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert f"{v1 / 'dataset.json'}: schema version 1, written by a vtp before the contact partner" in line
        assert line.endswith("regenerate the data with `vtp data`"), line
    assert {f.name: f.read_bytes() for f in v1.iterdir() if f.is_file()} == before
    assert not (tmp_path / "run").exists()
