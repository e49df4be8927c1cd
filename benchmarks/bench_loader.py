"""The data module against the training step: the loader must never starve training.

Loader: samples/s of `ShardDataModule` (train split, vision_prop keys, its workers) with no model.
Step: samples/s of one optimiser step of the vision_prop model on the same batch size (this process),
including the standardisation that the trainer applies to each batch after the loader.
Target (issue #3): the loader at least 5x faster than the step.
Reference for the reader: webdataset's own tar iteration and np.load on the same shards, one process.

    python benchmarks/bench_loader.py [--data data/small] [--batch_size 64] [--num_workers 2]
    python benchmarks/bench_loader.py --data tests' tiny data --smoke   # tiny sizes, one round: that it runs
"""

from __future__ import annotations

import argparse
import io
import statistics
import time

import lightning.pytorch as L
import numpy as np
import torch
import webdataset as wds

from vtp.core.modalities import BATCH_KEYS, keys_for
from vtp.data.datamodule import ShardDataModule
from vtp.data.shard_reader import NpyDecoder, read_samples
from vtp.model.cvae import CVAEConfig
from vtp.model.module import PerceptionModule
from vtp.sim.layout import FINGER

INPUTS, OUTPUTS = ["vision", "proprio"], ["proprio", "force"]


def loader_rate(dm: ShardDataModule, batches: int) -> float:
    loader = dm.train_dataloader()
    epoch = iter(loader)
    next(epoch)  # workers started
    start, n = time.perf_counter(), 0
    while n < batches * dm.batch_size:
        try:
            n += len(next(epoch)["action"])
        except StopIteration:  # the next epoch: workers start again and refill their buffers, as in training
            epoch = iter(loader)
    return n / (time.perf_counter() - start)


def reader_rates(shards: list[str], keys: list[str]) -> tuple[float, float]:
    """Samples/s of reading and decoding the members `keys` need: vtp's shard reader, webdataset's."""
    names = [BATCH_KEYS[k][0] for k in keys]
    decode = NpyDecoder()

    def rate(samples, load) -> float:
        start, n = time.perf_counter(), 0
        for sample in samples:
            for name in names:
                load(sample[name])
            n += 1
        return n / (time.perf_counter() - start)

    ours = rate((s for shard in shards for s in read_samples(shard)), decode)
    theirs = rate(wds.tarfile_samples([{"url": shard} for shard in shards]),
                  lambda b: np.load(io.BytesIO(b), allow_pickle=False))
    return ours, theirs


def step_rate(dm: ShardDataModule, batch: dict, steps: int, **sizes) -> float:
    """One optimiser step on a loader batch, standardised first as the trainer does (on_after_batch_transfer);
    ``sizes``: the model's, where not the defaults."""
    model = PerceptionModule(CVAEConfig(inputs=INPUTS, outputs=OUTPUTS, **sizes), layout=FINGER.to_json())
    # the optimiser `vtp fit` makes: configure_optimizers reads the trainer's max_epochs for its schedule
    model.trainer = L.Trainer(max_epochs=1, logger=False, enable_checkpointing=False, enable_progress_bar=False)
    opt = model.configure_optimizers()
    model.trainer = None  # compute_loss logs only inside a fit
    opt = opt["optimizer"] if isinstance(opt, dict) else opt
    model.train()

    def step():
        loss, _, _ = model.compute_loss(model.augment(dm.on_after_batch_transfer(dict(batch), 0)), "train")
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
    p.add_argument("--batches", type=int, default=200, help="batches timed per measure (steady state)")
    p.add_argument("--repeats", type=int, default=3, help="loader and step measured in turn; medians reported")
    p.add_argument("--steps", type=int, default=10, help="optimiser steps timed per measure")
    p.add_argument("--smoke", action="store_true",
                   help="batches of 8, a tiny model, one round: that it runs (the test suite's)")
    a = p.parse_args()
    sizes = {}
    if a.smoke:
        a.batch_size, a.batches, a.repeats, a.steps = min(a.batch_size, 8), 3, 1, 2
        sizes = dict(latent_dim=8, code_dim=16, hidden_dim=32, depth=1, cnn_channels=[8, 8, 16, 16])
    dm = ShardDataModule(a.data, batch_size=a.batch_size, num_workers=a.num_workers, keys=keys_for(INPUTS, OUTPUTS))
    batch = next(iter(ShardDataModule(a.data, batch_size=a.batch_size, num_workers=0, keys=dm.keys).train_dataloader()))
    loader, step, reading = [], [], []
    for _ in range(a.repeats):
        loader.append(loader_rate(dm, a.batches))
        step.append(step_rate(dm, batch, steps=a.steps, **sizes))
        reading.append(reader_rates(dm.shards("train")[:4], dm.keys))
    ours, theirs = statistics.median(r[0] for r in reading), statistics.median(r[1] for r in reading)
    print(f"torch threads {torch.get_num_threads()}, batch {a.batch_size}, loader workers {a.num_workers}, "
          f"medians of {a.repeats}")
    print(f"shard reading : {ours:8.0f} samples/s in one process, webdataset + np.load {theirs:.0f}: "
          f"{ours / theirs:.1f}x")
    print(f"loader        : {statistics.median(loader):8.0f} samples/s (range {min(loader):.0f}-{max(loader):.0f})")
    print(f"training step : {statistics.median(step):8.0f} samples/s (range {min(step):.0f}-{max(step):.0f}; "
          f"vision_prop, {'a tiny model' if sizes else 'latent 64'})")
    print(f"ratio loader/step {statistics.median(loader) / statistics.median(step):.1f}x (target >= 5)")


if __name__ == "__main__":
    main()
