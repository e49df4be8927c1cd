"""`vtp data floor`: the real simulator replays the tiny shards and branches them (vtp.sim.branching)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pybullet as pb
import pytest

from vtp.cli import main
from vtp.evaluation.force_floor import REPLAY_TOLERANCE_N, measure_floor
from vtp.sim.branching import jitter_boxes

from conftest import one_box_scene


def _box_xy(sim, box) -> np.ndarray:
    return np.array(pb.getBasePositionAndOrientation(box.uid, physicsClientId=sim.client)[0][:2])


def test_jitter_moves_a_free_box_and_leaves_a_touched_one():
    sim, box, angle, touch, radius = one_box_scene()
    rng = np.random.default_rng(0)
    before = _box_xy(sim, box)
    jitter_boxes(sim, rng, 0.002)
    moved = _box_xy(sim, box) - before
    assert 0 < np.abs(moved).max() < 0.02  # a few sigma of 2 mm
    sim.robot.command(np.array([angle, touch - 0.03, radius]), duration=1.0)  # press onto the box
    for _ in range(15):
        sim.step_interval(sim.cfg.substeps)
    assert pb.getContactPoints(bodyA=sim.robot.uid, bodyB=box.uid, physicsClientId=sim.client)
    pressed = _box_xy(sim, box)
    jitter_boxes(sim, rng, 0.002)
    assert np.array_equal(_box_xy(sim, box), pressed)
    sim.close()


def test_jitter_never_pushes_a_box_into_the_finger():
    sim, box, angle, touch, radius = one_box_scene()
    for reach in np.arange(radius - 0.2, radius, 0.001):  # the finger brought in toward the box, level with it
        sim.robot.reset((angle, touch - 0.03, reach))
        points = pb.getClosestPoints(box.uid, sim.robot.uid, 0.1, physicsClientId=sim.client)
        gap = min((p[8] for p in points), default=1)
        if gap < 0.005:
            break
    assert 0 < gap < 0.005  # just clear of the box
    rng, start = np.random.default_rng(1), _box_xy(sim, box)
    for _ in range(20):
        jitter_boxes(sim, rng, 0.01)  # a centimetre: half the draws would overlap the finger
        assert not pb.getClosestPoints(box.uid, sim.robot.uid, 0.0, physicsClientId=sim.client)
        pb.resetBasePositionAndOrientation(box.uid, (*start, box.half_extents[2]), (0, 0, 0, 1),
                                           physicsClientId=sim.client)
    sim.close()


def test_floor_replays_the_split_and_writes_its_table(tiny_data, tmp_path):
    out = tmp_path / "floor"
    assert main(["data", "floor", "--data", str(tiny_data), "--jitter", "0.001", "0.01", "--branches", "2",
                 "--every", "4", "--out", str(out), "--quiet"]) == 0
    result = json.loads((out / "floor.json").read_text())
    test_samples = json.loads((tiny_data / "dataset.json").read_text())["splits"]["test"]["samples"]
    assert result["samples"] == test_samples // 4  # steps 0, 4, 8 of each 12-step episode
    assert result["counts"]["all"] == result["samples"]
    assert result["replay_max_error_N"] <= REPLAY_TOLERANCE_N
    assert result["unperturbed_max_error_N"] == 0.0  # the offset-free branch is the episode's own interval
    for row in result["floor"].values():
        assert all(v is None or v >= 0 for v in row.values())
    assert (out / "floor.png").stat().st_size > 0
    assert "jitter 10 mm" in (out / "floor.md").read_text()


def test_floor_refuses_shards_of_other_physics(tiny_data, tmp_path, capsys):
    data = tmp_path / "other"
    shutil.copytree(tiny_data, data)
    manifest = json.loads((data / "dataset.json").read_text())
    manifest["config"]["sim"]["finger"]["stiffness"] *= 2  # not the physics these shards were written with
    (data / "dataset.json").write_text(json.dumps(manifest))
    assert main(["data", "floor", "--data", str(data), "--branches", "2", "--every", "6", "--quiet"]) == 1
    assert "replays with next force" in capsys.readouterr().err


def test_floor_rejects_bad_arguments(tiny_data):
    with pytest.raises(ValueError, match="branches"):
        measure_floor(tiny_data, branches=1)
    with pytest.raises(ValueError, match="jitter"):
        measure_floor(tiny_data, jitters=(0.0,))
