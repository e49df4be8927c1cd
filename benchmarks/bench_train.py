"""Training throughput of `vtp fit` against a plain torch loop training the same network on the same data.

Reference: a hand-written loop over tensors held in memory (the same PerceptionModule's ELBO, AdamW, one
``loss.backward()`` per batch, no Lightning, no logging) - what a user would write first. The figure is
`vtp fit`'s samples/s in its training epochs (the real CLI, the config's data path, validation excluded)
as a ratio of the loop's, measured in the same run.

    python benchmarks/bench_train.py --data data/small [--configs proprio vision_prop] [--batches 150] [--threads 2]
        [--set model.init_args.depth=2 --set model.init_args.hidden_dim=256 ...]   # another variant of the configs
    python benchmarks/bench_train.py --data tests' tiny data --smoke   # proprio, 2 epochs of 2 batches: that it runs
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch
from lightning.pytorch.callbacks import Callback

from vtp.core.modalities import keys_for
from vtp.data.datamodule import ShardDataModule
from vtp.data.integrity import read_manifest
from vtp.data.normalization import standardize
from vtp.training.lightning_cli import run_lightning


class EpochClock(Callback):
    """Samples/s of each training epoch, from its first batch's start to its last batch's end."""

    def __init__(self):
        self.rates: list[float] = []

    def on_train_epoch_start(self, trainer, pl_module):
        self.start, self.samples = None, 0

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if self.start is None:
            self.start = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.samples += len(batch["action"])

    def on_train_epoch_end(self, trainer, pl_module):
        self.rates.append(self.samples / (time.perf_counter() - self.start))


def vtp_fit_rate(config: str, data: str, batches: int, epochs: int, overrides: list[str] = ()) -> tuple[float, object]:
    clock = EpochClock()
    extra = [arg for item in overrides for arg in ("--" + item.split("=", 1)[0], item.split("=", 1)[1])]
    with tempfile.TemporaryDirectory() as out:
        cli = run_lightning(["--config", f"configs/{config}.yaml", *extra, "--data.init_args.root", data,
                             "--trainer.max_epochs", str(epochs), "--trainer.limit_train_batches", str(batches),
                             "--trainer.limit_val_batches", "2", "--trainer.enable_progress_bar", "false",
                             "--trainer.enable_model_summary", "false", "--trainer.callbacks=[]",
                             "--trainer.logger.init_args.save_dir", out, "--checkpoint.dirpath", out], run=False,
                            callbacks=[clock])
        cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    return max(clock.rates[1:] or clock.rates), cli.model  # the first epoch also reads the data into memory


def plain_loop_rate(model, data: str, batch_size: int, batches: int) -> float:
    """The same network and loss, a plain loop over standardised tensors in memory."""
    model = type(model)(**{k: v for k, v in model.hparams.items() if not k.startswith("_")}).train()
    dm = ShardDataModule(root=data, batch_size=batch_size, in_memory=True,
                         keys=keys_for(model.inputs, model.outputs, read_manifest(data)["keys"], model.extra_batch_keys))
    held = dm.held("train")
    n = min(len(held["action"]), batch_size * batches)
    tensors = standardize({k: v[:n] for k, v in held.items() if k not in ("episode", "step")}, dm.normalization)
    model.set_normalization(dm.normalization)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    best = 0.0
    for _ in range(2):  # the second pass, warm
        order, start = torch.randperm(n), time.perf_counter()
        for i in range(0, n - batch_size + 1, batch_size):
            rows = order[i : i + batch_size]
            loss = model.compute_loss(model.augment({k: v[rows] for k, v in tensors.items()}), "train")[0]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        best = max(best, (n - n % batch_size) / (time.perf_counter() - start))
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/small")
    p.add_argument("--configs", nargs="+", default=None, help="default: proprio vision_prop (--smoke: proprio)")
    p.add_argument("--batches", type=int, default=150, help="training batches per epoch")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a LightningCLI override of every config, e.g. model.init_args.depth=2 (repeatable)")
    p.add_argument("--smoke", action="store_true",
                   help="proprio, 2 epochs of 2 batches of 8, no loader workers: that it runs (the test suite's)")
    a = p.parse_args()
    epochs = 3  # the first also reads the data into memory: the best of the others is reported
    if a.smoke:
        a.batches, a.set, epochs = 2, [*a.set, "data.init_args.batch_size=8", "data.init_args.num_workers=0"], 2
    a.configs = a.configs or (["proprio"] if a.smoke else ["proprio", "vision_prop"])
    torch.set_num_threads(a.threads)
    print(f"{a.threads} torch thread(s), data {a.data}, {a.batches} batches per epoch"
          + (f", with {' '.join(a.set)}" if a.set else ""))
    for config in a.configs:
        ours, model = vtp_fit_rate(config, a.data, a.batches, epochs=epochs, overrides=a.set)
        batch_size = model.trainer.datamodule.batch_size
        reference = plain_loop_rate(model, a.data, batch_size, a.batches)
        print(f"{config:17s} vtp fit {ours:8.0f} samples/s | plain torch loop {reference:8.0f} samples/s | "
              f"ratio {ours / reference:.2f} (batch {batch_size})")


if __name__ == "__main__":
    main()
