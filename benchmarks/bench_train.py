"""Training throughput of `vtp fit` against a plain torch loop training the same network on the same data.

Reference: a hand-written loop over tensors held in memory (the same PerceptionModule's ELBO, AdamW, one
``loss.backward()`` per batch, no Lightning, no logging) - what a user would write first. The figure is
`vtp fit`'s samples/s in its training epochs (the real CLI, the config's data path, validation excluded)
as a ratio of the loop's. The two are interleaved in one process: after each training epoch of `vtp fit`, one
pass of the loop over as many batches, so that both see the same load of a shared machine; the ratio is the
median of the epochs' (the first epoch, which reads the data into memory, left out).

Variants (``--variant``, each applied to both sides alike): ``channels_last`` (the weights in channels-last
memory, as the image batches already are), ``bf16`` (bf16 autocast: ``--trainer.precision bf16-mixed`` for
`vtp fit`), ``compile`` (``torch.compile`` of the network).

    python benchmarks/bench_train.py --data data/small [--configs proprio vision_prop] [--batches 150] [--threads 2]
        [--variant plain channels_last bf16 compile] [--epochs 4]
        [--set model.init_args.network.depth=2 ...]   # another variant of the configs
    python benchmarks/bench_train.py --data tests' tiny data --smoke   # proprio, 2 epochs of 2 batches: that it runs
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import tempfile
import time

import torch
from lightning.pytorch.callbacks import Callback

from vtp.core.modalities import keys_for
from vtp.data.datamodule import ShardDataModule
from vtp.data.integrity import read_manifest
from vtp.data.normalization import standardize
from vtp.training.lightning_cli import run_lightning

VARIANTS = ("plain", "channels_last", "bf16", "compile")


def prepare(model, variant: str):
    """The network of ``model`` set up for ``variant`` (in place), and the context its steps run in."""
    if variant == "channels_last":
        model.to(memory_format=torch.channels_last)
    if variant == "compile":
        model.model.compile()
    if variant == "bf16":
        return lambda: torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext


class PlainLoop:
    """The same network and loss as a `vtp fit` model, trained by a plain loop over standardised tensors held in
    memory; :meth:`run_pass` trains ``batches`` batches and returns its samples/s."""

    def __init__(self, model, data: str, batch_size: int, batches: int, variant: str, device: torch.device):
        self.model = type(model)(**{k: v for k, v in model.hparams.items() if not k.startswith("_")}).train()
        dm = ShardDataModule(root=data, batch_size=batch_size, in_memory=True, verify=False,
                             keys=keys_for(self.model.inputs, self.model.outputs, read_manifest(data)["keys"],
                                           self.model.extra_batch_keys))
        held = dm.held("train")
        self.n = min(len(held["action"]), batch_size * batches)
        self.tensors = standardize({k: v[: self.n].to(device) for k, v in held.items() if k not in ("episode", "step")},
                                   dm.statistics)
        self.model.set_normalization(dm.statistics)
        self.model.to(device)
        self.sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
        self.context = prepare(self.model, variant)
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=1e-3)
        self.batch_size = batch_size

    def run_pass(self) -> float:
        self.sync()
        order, start, b = torch.randperm(self.n, device=self.model.device), time.perf_counter(), self.batch_size
        for i in range(0, self.n - b + 1, b):
            rows = order[i : i + b]
            with self.context():
                loss = self.model.compute_loss(self.model.augment({k: v[rows] for k, v in self.tensors.items()}),
                                               "train")[0]
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
        self.sync()
        return (self.n - self.n % b) / (time.perf_counter() - start)


class Interleaved(Callback):
    """Samples/s of each training epoch of the fit, from its first batch's start to its last batch's end (the
    validation that Lightning runs before the epoch's end left out), and
    after each, one pass of the plain loop (built at the fit's start from the fit's own model)."""

    def __init__(self, data: str, batches: int, variant: str):
        self.data, self.batches, self.variant = data, batches, variant
        self.fit_rates: list[float] = []
        self.loop_rates: list[float] = []

    def on_fit_start(self, trainer, pl_module):
        self.loop = PlainLoop(pl_module, self.data, trainer.datamodule.batch_size, self.batches, self.variant,
                              pl_module.device)
        if self.variant != "bf16":  # the fit's bf16 is the trainer's precision (measure)
            prepare(pl_module, self.variant)

    def on_train_epoch_start(self, trainer, pl_module):
        self.start, self.samples = None, 0

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if self.start is None:
            self.start = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.samples += len(batch["action"])
        if pl_module.device.type == "cuda" and batch_idx == trainer.num_training_batches - 1:
            torch.cuda.synchronize()  # the epoch's last batch done on the device
        self.end = time.perf_counter()

    def on_train_epoch_end(self, trainer, pl_module):
        # the epoch's training batches only: Lightning runs the validation loop before this hook
        self.fit_rates.append(self.samples / (self.end - self.start))
        self.loop_rates.append(self.loop.run_pass())

    def summary(self) -> tuple[float, float, float]:
        """(vtp fit's best epoch, the loop's best pass, the median ratio of the epochs after the first)."""
        pairs = list(zip(self.fit_rates, self.loop_rates))[1:] or list(zip(self.fit_rates, self.loop_rates))
        return max(f for f, _ in pairs), max(r for _, r in pairs), statistics.median(f / r for f, r in pairs)


def measure(config: str, data: str, batches: int, epochs: int, variant: str, overrides: list[str] = (),
            accelerator: str = "cpu"):
    clock = Interleaved(data, batches, variant)
    extra = [arg for item in overrides for arg in ("--" + item.split("=", 1)[0], item.split("=", 1)[1])]
    extra += ["--trainer.accelerator", accelerator, "--trainer.devices", "1"]
    if variant == "bf16":
        extra += ["--trainer.precision", "bf16-mixed"]
    with tempfile.TemporaryDirectory() as out:
        cli = run_lightning(["--config", f"configs/{config}.yaml", *extra, "--data.init_args.root", data,
                             "--data.init_args.verify", "false",
                             "--trainer.max_epochs", str(epochs), "--trainer.limit_train_batches", str(batches),
                             "--trainer.limit_val_batches", "2", "--trainer.enable_progress_bar", "false",
                             "--trainer.enable_model_summary", "false", "--trainer.callbacks=[]",
                             "--trainer.logger.init_args.save_dir", out, "--checkpoint.dirpath", out], run=False,
                            callbacks=[clock])
        cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    return clock, cli.datamodule.batch_size


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/small")
    p.add_argument("--configs", nargs="+", default=None, help="default: proprio vision_prop (--smoke: proprio)")
    p.add_argument("--batches", type=int, default=150, help="training batches per epoch")
    p.add_argument("--epochs", type=int, default=4, help="training epochs (each followed by a pass of the loop)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--accelerator", choices=("cpu", "gpu"), default="cpu",
                   help="where both train (gpu: the first CUDA device; benchmarks/gpu_check.sh)")
    p.add_argument("--variant", nargs="+", choices=VARIANTS, default=["plain"])
    p.add_argument("--epoch_samples", type=int, default=None,
                   help="also print the time of an epoch of this many samples")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a LightningCLI override of every config, e.g. model.init_args.network.depth=2 (repeatable)")
    p.add_argument("--smoke", action="store_true",
                   help="proprio, 2 epochs of 2 batches of 8, no loader workers: that it runs (the test suite's)")
    a = p.parse_args()
    if a.smoke:
        a.batches, a.epochs, a.set = 2, 2, [*a.set, "data.init_args.batch_size=8", "data.init_args.num_workers=0"]
    a.configs = a.configs or (["proprio"] if a.smoke else ["proprio", "vision_prop"])
    torch.set_num_threads(a.threads)
    print(f"{a.threads} torch thread(s), data {a.data}, {a.batches} batches per epoch, {a.epochs} epochs"
          + (f", with {' '.join(a.set)}" if a.set else ""))
    for variant in a.variant:
        for config in a.configs:
            try:
                clock, batch_size = measure(config, a.data, a.batches, a.epochs, variant, a.set, a.accelerator)
            except Exception as err:  # a variant this machine or this torch cannot run: say so, go on
                print(f"{config:17s} {variant:13s} failed: {type(err).__name__}: {str(err).splitlines()[0][:160]}")
                continue
            ours, reference, ratio = clock.summary()
            print(f"{config:17s} {variant:13s} vtp fit {ours:8.0f} samples/s | plain torch loop {reference:8.0f} "
                  f"samples/s | ratio {ratio:.2f} (batch {batch_size}; median of {max(len(clock.fit_rates) - 1, 1)} "
                  "interleaved epochs)")
            if a.epoch_samples:
                print(f"{config:17s} {variant:13s} an epoch of {a.epoch_samples} samples: "
                      f"{a.epoch_samples / ours / 60:.1f} min at vtp fit's rate")


if __name__ == "__main__":
    main()
