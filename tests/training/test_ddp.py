"""DDP computes what one process does: a 2-rank gloo fit on the CPU, half the batch per rank, gives the
validation and test metrics of a 1-process fit of the same global batch, every split read once across ranks.

What it takes (vtp.model.noise): the data in memory (each rank takes every other sample of the epoch's one
permutation, so the two halves make the 1-process batch) and ``keyed_noise`` (each sample's latent noise from
its episode and step, not from the place it takes in a rank's batch). The metrics are torchmetrics states,
summed over ranks; test_metrics.json is written by rank 0 alone.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import fit_args

ROOT = Path(__file__).parents[2]
SAME = ("--data.init_args.in_memory", "true", "--model.init_args.keyed_noise", "true", "--trainer.max_epochs", "2",
        "--test_after_fit", "true", "--trainer.callbacks+=vtp.data.audit.SampleAudit")


def fit(data: Path, run: Path, batch: int, *extra: str) -> subprocess.CompletedProcess:
    args = fit_args("proprio", data, run, *SAME, f"--trainer.callbacks.out_dir={run / 'audit'}",
                    "--data.init_args.batch_size", str(batch), *extra)
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "vtp.cli", *args], capture_output=True, text=True, env=env,
                          timeout=300)


def val_scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (folder,) = {p.parent for p in run.rglob("events.out.tfevents.*")}  # rank 0's logger alone writes (fit, test)
    acc = EventAccumulator(str(folder))
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"] if t.startswith("val/")}


def read_pairs(path: Path) -> list[tuple[int, int]]:
    return [tuple(p) for p in json.loads(path.read_text())]


@pytest.mark.slow  # two fits, one of them two processes: ~80 s on 2 busy cores
def test_two_ranks_compute_the_metrics_of_one_process(tiny_data, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    done = fit(tiny_data, one, 8)
    assert done.returncode == 0, done.stderr[-3000:]
    done = fit(tiny_data, two, 4, "--trainer.strategy", "ddp", "--trainer.devices", "2", "--trainer.accelerator", "cpu")
    assert done.returncode == 0, done.stderr[-3000:]

    (a,), (b,) = (list(run.rglob("test_metrics.json")) for run in (one, two))
    a, b = json.loads(a.read_text()), json.loads(b.read_text())
    assert set(a) == set(b) and any(k.startswith("test/rmse_force") for k in a)
    for key, value in a.items():
        both_nan = math.isnan(value) and math.isnan(b[key])
        assert math.isclose(value, b[key], rel_tol=1e-4, abs_tol=1e-6) or both_nan, key
    va, vb = val_scalars(one), val_scalars(two)
    assert set(va) == set(vb) and "val/rmse_force" in va and len(va["val/loss"]) == 2  # both epochs' passes
    for tag, values in va.items():
        assert [s for s, _ in values] == [s for s, _ in vb[tag]], tag
        assert [v for _, v in values] == pytest.approx([v for _, v in vb[tag]], rel=1e-4, abs=1e-6), tag

    # every split read once across the ranks, each sample by one rank
    audit = two / "audit"
    for split, names in (("val", ["val_rank{r}_epoch1.json"]), ("test", ["test_rank{r}.json"]),
                         ("train", ["samples_rank{r}_epoch0.json", "samples_rank{r}_epoch1.json"])):
        for name in names:
            ranks = [read_pairs(audit / name.format(r=r)) for r in (0, 1)]
            whole = read_pairs(one / "audit" / name.format(r=0))
            assert ranks[0] and ranks[1] and not set(ranks[0]) & set(ranks[1]), name
            assert sorted(ranks[0] + ranks[1]) == sorted(whole), name  # the 1-process run's samples, once each
            if split == "train":  # the global batches themselves: rank 0 and 1 halves interleave into one's batch
                assert [sorted(ranks[0][i:i + 4] + ranks[1][i:i + 4]) for i in range(0, len(ranks[0]), 4)] == \
                    [sorted(whole[i:i + 8]) for i in range(0, len(whole), 8)], name
