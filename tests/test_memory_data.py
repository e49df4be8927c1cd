"""The in-memory data path: the same samples as the shard stream, a new full permutation each epoch."""

from __future__ import annotations

import json

import pytest
import torch

from vtp.cli import main
from vtp.data.datamodule import ShardDataModule

from conftest import fit_args

KEYS = ["proprio", "next_proprio", "force", "next_force", "action", "vision"]


def sample_ids(batches) -> list[tuple[int, int]]:
    return [(int(e), int(s)) for b in batches for e, s in zip(b["episode"], b["step"])]


def test_memory_batches_hold_the_stream_samples(tiny_data):
    streamed = ShardDataModule(root=str(tiny_data), batch_size=5, keys=KEYS, num_workers=0)
    held = ShardDataModule(root=str(tiny_data), batch_size=5, keys=KEYS, in_memory=True)
    for split in ("val", "test"):  # evaluation: stored order, the last partial batch kept, identical values
        a, b = list(streamed.val_dataloader() if split == "val" else streamed.test_dataloader()), \
            list(held.val_dataloader() if split == "val" else held.test_dataloader())
        assert sample_ids(a) == sample_ids(b) and len(sample_ids(b)) == held.samples(split)
        for key in KEYS:
            assert torch.equal(torch.cat([x[key] for x in a]), torch.cat([x[key] for x in b])), key

    loader = held.train_dataloader()
    n = held.samples("train")
    epochs = []
    for epoch in range(2):
        loader.epoch_fn = lambda epoch=epoch: epoch  # what the trainer tells it
        batches = list(loader)
        assert len(batches) == len(loader) == n // 5 and all(len(b["action"]) == 5 for b in batches)
        ids = sample_ids(batches)
        assert len(set(ids)) == len(ids) == n - n % 5  # a permutation, the last partial batch dropped
        epochs.append(ids)
    assert epochs[0] != epochs[1]
    assert held.held("train")["vision"].dtype == torch.uint8  # stored dtypes in memory; standardised per batch


def test_fit_in_memory(tiny_data, tmp_path):
    main(fit_args("vision_prop", tiny_data, tmp_path, "--data.init_args.in_memory", "true", "--trainer.max_epochs", "1",
                  "--test_after_fit", "true"))
    metrics = json.loads(next(tmp_path.rglob("test_metrics.json")).read_text())
    assert metrics["test/rmse_force"] > 0


def test_train_shards_takes_the_first_training_shards(tiny_data):
    manifest = json.loads((tiny_data / "dataset.json").read_text())["splits"]
    first = manifest["train"]["shard_sizes"][0]
    full = ShardDataModule(root=str(tiny_data), batch_size=4, keys=KEYS, in_memory=True)
    part = ShardDataModule(root=str(tiny_data), batch_size=4, keys=KEYS, in_memory=True, train_shards=1)
    assert part.samples("train") == first < full.samples("train")
    held = part.held("train")
    assert len(held["action"]) == first
    assert torch.equal(held["action"], full.held("train")["action"][:first])  # the stored order's prefix
    assert part.samples("val") == full.samples("val") and part.samples("test") == full.samples("test")
    streamed = ShardDataModule(root=str(tiny_data), batch_size=4, keys=KEYS, num_workers=0, train_shards=1)
    assert sorted(sample_ids(streamed.train_dataloader())) == sorted(sample_ids(part.train_dataloader()))
    for bad in (0, len(manifest["train"]["shards"]) + 1, True):
        with pytest.raises(ValueError, match="train_shards"):
            ShardDataModule(root=str(tiny_data), train_shards=bad)
