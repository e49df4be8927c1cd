"""Every script of benchmarks/ in its --smoke mode (tiny sizes, one round) on the tiny data, run as `make bench` runs
it (a process started in the repository root): each exits 0 and prints its ratio against its reference. The
figures themselves are not judged: at these sizes, on a shared machine, they measure nothing."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from conftest import REPO, TINY, start_scripts

BENCHMARKS = {  # script: (its arguments besides --smoke, "{data}" the tiny data; its ratio line)
    "bench_sim.py": (["--config", str(TINY)], r"physics step .* new +\d+\.\d+x faster \(target"),
    "bench_loader.py": (["--data", "{data}"], r"ratio loader/step +\d+\.\d+x \(target"),
    "bench_latency.py": ([], r"ONNX Runtime .*PyTorch eager .* on the same inputs: +\d+\.\d+x faster"),
    "bench_train.py": (["--data", "{data}"], r"vtp fit .* plain torch loop .* ratio \d+\.\d+ \(batch"),
    "bench_control.py": (["--scene", str(TINY)], r"nn\.Linear layers +\d+\.\d+x, via Predictor +\d+\.\d+x the time"),
}


@pytest.fixture(scope="module")
def smoke_runs(tiny_data):
    """The five smoke runs, started together (two at a time)."""
    return start_scripts({script: [REPO / "benchmarks" / script, "--smoke", *(a.format(data=tiny_data) for a in args)]
                          for script, (args, _) in BENCHMARKS.items()})


def test_every_benchmark_has_its_smoke_run():
    """Here, or in a test file of its own beside this one (test_bench_scale.py: bench_scale.py, slow: DDP)."""
    scripts = {p.name for p in (REPO / "benchmarks").glob("bench_*.py")}
    own = {p.name.removeprefix("test_") for p in Path(__file__).parent.glob("test_bench_*.py")}
    assert set(BENCHMARKS) <= scripts and scripts - set(BENCHMARKS) <= own, sorted(scripts - set(BENCHMARKS) - own)


@pytest.mark.parametrize("script", BENCHMARKS)
def test_a_benchmark_runs_in_its_smoke_mode_and_prints_its_ratio(script, smoke_runs):
    proc = smoke_runs[script].result()
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert re.search(BENCHMARKS[script][1], proc.stdout), proc.stdout[-3000:]
