"""Shared fixtures: tiny shards from the real simulator, and the real CLI on tiny configs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as pb
import pytest

from vtp.cli import main
from vtp.data.config import load_data_config
from vtp.data.writer import generate
from vtp.sim.config import SimConfig
from vtp.sim.episode import Simulation

CONF = Path(__file__).parent / "conf"


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    """6 episodes x 12 transitions of the real scene: train 48, val 12, test 12 samples, 2+ shards each."""
    out = tmp_path_factory.mktemp("tiny_data")
    generate(load_data_config(CONF / "data_tiny.yaml"), out, progress=False)
    return out


def fit_args(config: str, data: Path, run_dir: Path, *extra: str) -> list[str]:
    """`vtp fit` arguments for a tiny config of tests/conf, writing under ``run_dir``."""
    return [
        "fit", "--config", str(CONF / f"{config}.yaml"),
        "--data.init_args.root", str(data),
        "--trainer.logger.init_args.save_dir", str(run_dir),
        "--checkpoint.dirpath", str(run_dir / "checkpoints"),
        *extra,
    ]


@pytest.fixture(scope="session")
def tiny_checkpoint(tiny_data, tmp_path_factory) -> Path:
    """A vision_prop model fitted for 2 epochs on the tiny data, through the real CLI."""
    run_dir = tmp_path_factory.mktemp("tiny_run")
    main(fit_args("vision_prop", tiny_data, run_dir))
    return run_dir / "checkpoints" / "last.ckpt"


def one_box_scene(seed: int = 3) -> tuple[Simulation, object, float, float, float]:
    """A default scene with a single box: (sim, box, q1, q2, q3) where the arm pose (q1, q2, q3) hangs the
    straight finger's tip exactly at the top of the box; lower q2 to press on it."""
    cfg = SimConfig()
    cfg.boxes.count = (1, 1)
    sim = Simulation(cfg)
    sim.reset(np.random.default_rng(seed))
    box = sim.boxes[0]
    (x, y, _), _ = pb.getBasePositionAndOrientation(box.uid, physicsClientId=sim.client)
    finger_length = cfg.finger.n_links * cfg.finger.link_length + 0.02
    return sim, box, float(np.arctan2(y, x)), 2 * box.half_extents[2] + finger_length, float(np.hypot(x, y))
