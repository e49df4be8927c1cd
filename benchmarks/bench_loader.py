"""The data module against the training step: the loader must never starve training.

Loader: samples/s of `ShardDataModule` (train split, vision_prop keys, its workers) with no model.
Step: samples/s of one optimiser step of the vision_prop model on the same batch size (this process).
Target (issue #3): the loader at least 5x faster than the step.

    python benchmarks/bench_loader.py [--data data/small] [--batch_size 64] [--num_workers 2]
"""

from __future__ import annotations

import argparse
import time

import torch

from vtp.data.datamodule import ShardDataModule, keys_for
from vtp.model.module import PerceptionModule

INPUTS, OUTPUTS = ["vision", "proprio"], ["proprio", "force"]


def loader_rate(dm: ShardDataModule, batches: int) -> float:
    loader = iter(dm.train_dataloader())
    next(loader)  # workers started
    start, n = time.perf_counter(), 0
    for _ in range(batches):
        n += len(next(loader)["action"])
    return n / (time.perf_counter() - start)


def step_rate(batch: dict, steps: int) -> float:
    model = PerceptionModule(inputs=INPUTS, outputs=OUTPUTS)
    opt = model.configure_optimizers()
    opt = opt["optimizer"] if isinstance(opt, dict) else opt
    model.train()

    def step():
        loss, _, _ = model.compute_loss(batch, "train")
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * len(batch["action"]) / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/small")
    p.add_argument("--batch_size", type=int, default=64)
    p.add_argument("--num_workers", type=int, default=2)
    p.add_argument("--batches", type=int, default=40)
    a = p.parse_args()
    dm = ShardDataModule(a.data, batch_size=a.batch_size, num_workers=a.num_workers, keys=keys_for(INPUTS, OUTPUTS))
    loader = loader_rate(dm, a.batches)
    batch = next(iter(ShardDataModule(a.data, batch_size=a.batch_size, num_workers=0, keys=dm.keys).train_dataloader()))
    step = step_rate(batch, steps=10)
    print(f"torch threads {torch.get_num_threads()}, batch {a.batch_size}, loader workers {a.num_workers}")
    print(f"loader        : {loader:8.0f} samples/s")
    print(f"training step : {step:8.0f} samples/s (vision_prop, latent 64)")
    print(f"ratio loader/step {loader / step:.1f}x (target >= 5)")


if __name__ == "__main__":
    main()
