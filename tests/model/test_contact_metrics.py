"""Contact regimes and contact-prediction metrics against a plain numpy reference, on fixed and real data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vtp.core.schema import CONTACT_THRESHOLD_N
from vtp.data.datamodule import ShardDataModule
from vtp.model.contact_metrics import PARTNER_REGIMES, REGIMES, ContactMetrics, contact_metrics, regime_masks

from conftest import assert_matches, fixed_batch, reference_metrics

THR = CONTACT_THRESHOLD_N


def test_regime_masks_partition_the_samples_in_numpy_and_torch():
    b = fixed_batch()
    masks = regime_masks(b["force"], b["next_force"], b["object_force"], b["next_object_force"])
    stacked = np.stack([masks[r] for r in REGIMES])
    assert (stacked.sum(0) == 1).all() and stacked.any(1).all()  # a partition, with every regime present
    in_contact_next = (b["next_force"] > THR).any(1)
    assert ((masks["object"] ^ masks["ground"]) == in_contact_next).all()
    assert not (masks["object"] & masks["ground"]).any()
    assert (masks["object_onset"] <= masks["object"]).all()
    as_torch = regime_masks(*(torch.from_numpy(b[k])
                              for k in ("force", "next_force", "object_force", "next_object_force")))
    assert all((as_torch[k].numpy() == masks[k]).all() for k in masks)
    assert set(regime_masks(b["force"], b["next_force"])) == set(REGIMES)  # no partner data: no partner masks


def test_regime_masks_partition_the_real_shards(tiny_data):
    dm = ShardDataModule(str(tiny_data), batch_size=7, num_workers=0, keys=["force", "next_force"])
    counts = np.zeros(len(REGIMES), int)
    for batch in dm.split_loader("train"):
        force, next_force = (dm.statistics.destandardize("force", batch[k]) for k in ("force", "next_force"))
        masks = regime_masks(force, next_force)
        stacked = torch.stack([masks[r] for r in REGIMES])
        assert (stacked.sum(0) == 1).all()
        counts += stacked.sum(1).numpy()
    assert counts.sum() == dm.samples("train") and counts[REGIMES.index("sustained")] > 0


def test_metrics_accumulated_over_batches_equal_the_numpy_reference():
    b = fixed_batch()
    reference = reference_metrics(**b)
    assert {f"force_rmse_{r}" for r in REGIMES + PARTNER_REGIMES} <= set(reference)
    assert {"contact_auroc", "contact_auroc_onset"} <= set(reference)
    metric = ContactMetrics()
    for part in (slice(0, 37), slice(37, 61), slice(61, None)):  # uneven batches
        metric.update(*(torch.from_numpy(b[k][part]) for k in ("pred", "force", "next_force", "object_force",
                                                                "next_object_force")))
    assert_matches(metric.compute(), reference)
    # the one-call form the baselines use: the same numbers
    assert_matches(contact_metrics(b["force"], b["next_force"], b["pred"], b["object_force"], b["next_object_force"]),
                   reference)
    metric.reset()
    assert metric.compute() == {}


def test_classifier_scores_and_no_partner_data():
    b = fixed_batch(seed=1)
    proba = np.clip(b["pred"].max(1) / 5, 0, 1)
    got = contact_metrics(b["force"], b["next_force"], score=proba, predicted=proba > 0.5)
    reference = reference_metrics(None, b["force"], b["next_force"], score=proba, predicted=proba > 0.5)
    assert_matches(got, {k: v for k, v in reference.items() if not k.startswith("n_")})  # no RMSE without a force
    plain = contact_metrics(b["force"], b["next_force"], b["pred"])
    assert not any(k.endswith(PARTNER_REGIMES) for k in plain)
    assert plain["force_rmse_onset"] == pytest.approx(reference_metrics(**b)["force_rmse_onset"], rel=1e-6)


def test_one_class_has_no_auroc_and_zero_division_gives_zero():
    force = np.zeros((6, 20), np.float32)
    got = contact_metrics(force, force, pred_next_force=force)  # all free, nothing predicted
    assert got["n_free"] == 6 and got["force_rmse_free"] == 0 and "force_rmse_onset" not in got and got["n_onset"] == 0
    assert "contact_auroc" not in got and got["contact_precision"] == got["contact_recall"] == got["contact_f1"] == 0


def test_large_forces_keep_their_order_for_auroc():
    """torchmetrics would squash scores outside [0, 1] with a sigmoid, which ties every force above ~37 N."""
    force = np.zeros((4, 20), np.float32)
    next_force = force.copy()
    next_force[[1, 3], 0] = 1.0
    pred = force.copy()
    pred[:, 0] = [60.0, 80.0, 100.0, 120.0]  # contact ranked right: 1 > 0 and 3 > 0, 2; 1 < 2
    assert contact_metrics(force, next_force, pred)["contact_auroc"] == pytest.approx(0.75)
