"""Scaling past one core: samples/s of `vtp data` at 1, 2, 4, 8 and 16 workers, as local processes and as Ray
tasks, and the training samples/s of a DDP `vtp fit` at 1 and 2 processes, each as a ratio to one worker.

Weak scaling: each worker gets the same work (``--episodes_per_worker`` episodes of one shard each), so W
workers that scale perfectly write W times the samples/s of one; the target is 16 workers >= 0.8 x 16 x one
worker. A worker count beyond this machine's cores is skipped with a note (it would measure time sharing, not
scaling): run this on a machine with 16 cores for the 16-worker figure. The times include each launcher's start
(the pool's spawned interpreters, Ray's worker processes) but not Ray's own start (``ray.init``, once).

One worker runs in the `vtp data` process itself (no pool to spawn), so on runs this short the start of the
others' processes weighs on their ratio: give more --episodes_per_worker to see past it.

DDP: the tiny proprio model on a dataset of its own (``--ddp_episodes``), in memory, gloo on the CPU, the same batch per
rank; samples/s of the training epochs (Lightning's Timer, validation off) over both ranks.

    python benchmarks/bench_scale.py [--workers 1 2 4 8 16] [--launchers local ray] [--episodes_per_worker 4]
    python benchmarks/bench_scale.py --smoke   # 1 and 2 workers, 1 episode each, DDP for 1 epoch: that it runs
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from vtp.data.config import load_data_config
from vtp.data.writer import generate

ROOT = Path(__file__).parents[1]
TINY = ROOT / "tests" / "conf" / "data_tiny.yaml"


def data_rate(config: Path, workers: int, episodes_per_worker: int, launcher: str, out: Path) -> float:
    """Samples/s of one `vtp data` run of ``workers`` x ``episodes_per_worker`` episodes, one shard each."""
    episodes = max(3, workers * episodes_per_worker)  # train, val and test get one episode at least
    cfg = load_data_config(config, episodes=episodes, workers=workers)
    cfg.shard_size, cfg.min_shards = cfg.steps, 1  # one shard per episode: every worker has whole shards
    start = time.perf_counter()
    manifest = generate(cfg, out, progress=False, launcher=launcher)
    return manifest["samples"] / (time.perf_counter() - start)


def ddp_rate(data: Path, processes: int, epochs: int, out: Path) -> float:
    """Training samples/s of `vtp fit` (tests' tiny proprio model, in memory) on ``processes`` gloo ranks."""
    args = ["fit", "--config", str(ROOT / "tests" / "conf" / "proprio.yaml"), "--data.init_args.root", str(data),
            "--data.init_args.in_memory", "true", "--data.init_args.batch_size", "8",
            "--trainer.max_epochs", str(epochs), "--trainer.limit_val_batches", "0",
            "--trainer.num_sanity_val_steps", "0", "--trainer.devices", str(processes), "--trainer.accelerator", "cpu",
            "--trainer.callbacks+=lightning.pytorch.callbacks.Timer", "--trainer.callbacks.interval=step",
            "--trainer.logger.init_args.save_dir", str(out), "--checkpoint.dirpath", str(out / "checkpoints")]
    if processes > 1:
        args += ["--trainer.strategy", "ddp"]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    done = subprocess.run([sys.executable, "-m", "vtp.cli", *args], capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise RuntimeError(f"vtp fit on {processes} process(es) failed:\n{done.stderr[-3000:]}")
    state = torch.load(out / "checkpoints" / "last.ckpt", weights_only=False)
    seconds = next(v for k, v in state["callbacks"].items() if k.startswith("Timer"))["time_elapsed"]["train"]
    train = json.loads((data / "dataset.json").read_text())["splits"]["train"]["samples"]
    per_rank = train // processes // 8 * 8  # each rank's whole batches
    return epochs * per_rank * processes / seconds


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    p.add_argument("--launchers", nargs="+", choices=("local", "ray"), default=["local", "ray"])
    p.add_argument("--episodes_per_worker", type=int, default=4)
    p.add_argument("--config", type=Path, default=TINY,
                   help="the data config whose scene is simulated (default: tests' tiny)")
    p.add_argument("--ddp", type=int, nargs="+", default=[1, 2], help="DDP process counts")
    p.add_argument("--epochs", type=int, default=5, help="DDP training epochs")
    p.add_argument("--ddp_episodes", type=int, default=40, help="episodes of the DDP fit's data")
    p.add_argument("--smoke", action="store_true", help="1 and 2 workers, 1 episode each, local only, DDP 1 epoch")
    a = p.parse_args()
    if a.smoke:
        a.workers, a.launchers, a.episodes_per_worker, a.epochs, a.ddp_episodes = [1, 2], ["local"], 1, 1, 8
    cores = len(os.sched_getaffinity(0))
    print(f"# {cores} cores here; {a.episodes_per_worker} episodes per worker ({a.config.name})")
    if "ray" in a.launchers:
        try:
            import ray
        except ImportError:
            print("# ray: not installed (pip install '.[ray]'), skipped")
            a.launchers = [x for x in a.launchers if x != "ray"]
        else:
            ray.init(num_cpus=cores, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for launcher in a.launchers:
            one = None
            for w in a.workers:
                if w > cores:
                    print(f"vtp data {launcher:5s} {w:2d} workers: skipped, more workers than the {cores} cores here")
                    continue
                out = tmp / f"{launcher}_{w}"
                rate = data_rate(a.config, w, a.episodes_per_worker, launcher, out)
                one = one or rate
                print(f"vtp data {launcher:5s} {w:2d} workers: {rate:7.1f} samples/s, {rate / one:5.2f} x one worker "
                      f"(perfect: {w}; target at 16: >= {0.8 * 16:.1f})", flush=True)
        one, ddp_data = None, tmp / "ddp_data"
        if a.ddp:
            config = load_data_config(a.config, episodes=a.ddp_episodes, workers=min(2, cores))
            generate(config, ddp_data, progress=False)
        for n in a.ddp:
            if n > cores:
                print(f"vtp fit ddp {n} processes: skipped, more processes than the {cores} cores here")
                continue
            rate = ddp_rate(ddp_data, n, a.epochs, tmp / f"ddp_{n}")
            one = one or rate
            print(f"vtp fit ddp {n} process(es): {rate:7.1f} training samples/s, {rate / one:5.2f} x one process",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
