"""The in-memory data path: the same samples as the shard stream, a new full permutation each epoch."""

from __future__ import annotations

import json

import pytest
import torch

from vtp.data.datamodule import ShardDataModule

from conftest import fit_args, run_vtp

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
    run_vtp(fit_args("vision_prop", tiny_data, tmp_path, "--data.init_args.in_memory", "true",
                     "--trainer.max_epochs", "1", "--test_after_fit", "true"))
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


def test_held_frames_show_an_earlier_frame_of_the_same_episode(tiny_data):
    """held_frames K: about held_frame_p of the training samples show their episode's frame of 1..K steps before,
    never another episode's, and everything else of theirs is their own; evaluation keeps its own frames."""
    held = ShardDataModule(root=str(tiny_data), batch_size=4, keys=KEYS, in_memory=True, held_frames=3,
                           held_frame_p=0.5)
    table = held.held("train")
    row = {(int(e), int(s)): i for i, (e, s) in enumerate(zip(table["episode"], table["step"]))}
    shown_lags = []
    for batch in held.train_dataloader():
        for i, (e, s) in enumerate(zip(batch["episode"].tolist(), batch["step"].tolist())):
            assert torch.equal(batch["proprio"][i], table["proprio"][row[(e, s)]])
            lags = [lag for lag in range(0, min(s, 3) + 1)
                    if torch.equal(batch["vision"][i], table["vision"][row[(e, s - lag)]])]
            assert lags, f"episode {e} step {s} shows no frame of its own episode's last 3 steps"
            shown_lags.append(lags)
    held_share = sum(0 not in lags for lags in shown_lags) / len(shown_lags)
    assert 0.2 < held_share < 0.8 and any(3 in lags for lags in shown_lags)
    val = held.held("val")["vision"]
    assert torch.equal(torch.cat([b["vision"] for b in held.val_dataloader()]), val)


def test_held_frames_need_each_episode_in_step_order(tiny_data):
    from vtp.data.memory import MemoryBatches

    table = ShardDataModule(root=str(tiny_data), batch_size=4, keys=KEYS, in_memory=True).held("train")
    MemoryBatches(table, 4, train=True, held_frames=2)  # stored order
    swapped = {k: torch.cat([t[1:2], t[:1], t[2:]]) for k, t in table.items()}
    with pytest.raises(ValueError, match="stored order"):
        MemoryBatches(swapped, 4, train=True, held_frames=2)


def test_held_frames_need_the_split_in_memory_and_the_camera(tiny_data):
    with pytest.raises(ValueError, match="in_memory"):
        ShardDataModule(root=str(tiny_data), keys=KEYS, held_frames=2)
    with pytest.raises(ValueError, match="held_frame_p"):
        ShardDataModule(root=str(tiny_data), keys=KEYS, in_memory=True, held_frames=2, held_frame_p=1.5)
    blind = [k for k in KEYS if k != "vision"]  # a model without the camera has no frame to hold
    with pytest.raises(ValueError, match="reads none"):
        ShardDataModule(root=str(tiny_data), keys=blind, in_memory=True, held_frames=2).setup()


def test_next_step_keys_come_from_each_episodes_next_step(tiny_data):
    """next_object_distance: a row's object_distance of its episode's next step, NaN at an episode's last step,
    whatever the rows' order; only from the split in memory, and never among the keys of a model-less read."""
    from vtp.core.modalities import keys_for
    from vtp.data.memory import next_step_values

    keys = [*KEYS, "next_object_distance"]
    table = ShardDataModule(root=str(tiny_data), batch_size=4, keys=keys, in_memory=True).held("train")
    assert "object_distance" not in table  # read to derive the key asked for, and not kept
    stored = ShardDataModule(root=str(tiny_data), batch_size=4, keys=["object_distance"], in_memory=True).held("train")
    row = {(int(e), int(s)): i for i, (e, s) in enumerate(zip(table["episode"], table["step"]))}
    last = 0
    for (e, s), i in row.items():
        if (e, s + 1) in row:
            assert torch.equal(table["next_object_distance"][i], stored["object_distance"][row[(e, s + 1)]])
        else:
            assert torch.isnan(table["next_object_distance"][i]).all()
            last += 1
    assert last == len(set(table["episode"].tolist()))  # one last step per episode
    shuffled = torch.randperm(len(table["step"]), generator=torch.Generator().manual_seed(0))
    again = next_step_values(stored["object_distance"][shuffled], table["episode"][shuffled], table["step"][shuffled])
    torch.testing.assert_close(again, table["next_object_distance"][shuffled], equal_nan=True)
    batch = next(iter(ShardDataModule(root=str(tiny_data), batch_size=4, keys=keys, in_memory=True).train_dataloader()))
    assert batch["next_object_distance"].shape == (4, 20)
    with pytest.raises(ValueError, match="in_memory"):
        ShardDataModule(root=str(tiny_data), keys=keys).setup()
    assert "next_object_distance" not in keys_for(None, None, ["object_distance.npy"])
