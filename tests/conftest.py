"""Shared fixtures: tiny shards from the real simulator, and the real CLI on tiny configs."""

from __future__ import annotations

from pathlib import Path

import pytest

from vtp.cli import main
from vtp.data.config import load_data_config
from vtp.data.writer import generate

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
