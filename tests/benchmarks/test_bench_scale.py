"""benchmarks/bench_scale.py --smoke runs: 1 and 2 local workers of `vtp data`, DDP at 1 and 2 processes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]


@pytest.mark.slow  # three `vtp data` runs and a 2-process fit: ~60 s on 2 busy cores
def test_bench_scale_smoke_prints_its_ratios():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_scale.py"), "--smoke"],
                          capture_output=True, text=True, env=env, timeout=600, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.splitlines()
    assert any("vtp data local  1 workers" in line and "1.00 x one worker" in line for line in lines), done.stdout
    assert any("vtp fit ddp 1 process(es)" in line for line in lines), done.stdout
    assert any("vtp fit ddp 2 process(es)" in line or "skipped" in line for line in lines), done.stdout
