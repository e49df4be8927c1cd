"""How well the distance at t+1 can be foreseen without the camera: an MLP on data/control's training split
from (proprio, velocity, action) alone; from those plus each link's measured distance to the nearest box at t;
and from those plus the true state of the three boxes nearest the arm's azimuth (vtp.evaluation.baselines.box_features:
pose in the arm's frame, size, mass; privileged: what a perfect image reader would give), to each link's
distance at t+1. Scored on the test split as next_distance_on_test.py scores the model's head (step 1),
onsets included.

    python docs/results/control/next_distance/privileged_next_distance.py [--data data/control] [--epochs 30]
"""
import argparse

import torch
from torch import nn

from vtp.control.diagnostics import by_distance
from vtp.core.schema import OBJECT_DISTANCE_CLIP
from vtp.data import ShardDataModule
from vtp.evaluation.baseline_features import box_features, read_split
from vtp.sim.layout import Q1_INDEX as Q1

KEYS = ["proprio", "velocity", "action", "object_distance", "next_object_distance"]
TOUCH = 0.002  # m
BOXES = 3

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--data", default="data/control", help="the `vtp data` folder to fit and score on (%(default)s)")
p.add_argument("--epochs", type=int, default=30, help="training epochs of each MLP (%(default)s)")
a = p.parse_args()
torch.set_num_threads(1)
torch.manual_seed(0)
dm = ShardDataModule(a.data, in_memory=True, keys=KEYS)
dm.setup()
norm = dm.statistics


def table(split: str) -> dict:
    held = dm.held(split)
    batch = dm.on_after_batch_transfer({k: held[k] for k in KEYS}, 0)
    raw = read_split(dm, split)  # the same stored order, with each sample's meta.json
    assert [m["step"] for m in raw["meta"]] == held["step"].tolist()
    batch["boxes"] = torch.from_numpy(box_features(raw["meta"], raw["proprio"][:, Q1], BOXES))
    known = torch.isfinite(batch["next_object_distance"]).all(-1)
    return {k: v[known] for k, v in batch.items()}


train, test = table("train"), table("test")
mean, std = train["boxes"].mean(0), train["boxes"].std(0)
std = torch.where(std > 1e-3, std, torch.ones_like(std))  # a constant column (the first box is always there): unscaled
train["boxes"], test["boxes"] = (train["boxes"] - mean) / std, (test["boxes"] - mean) / std
blind = ("proprio", "velocity", "action")
for features in (blind, (*blind, "object_distance"), (*blind, "object_distance", "boxes")):
    x, xt = (torch.cat([t[k] for k in features], -1) for t in (train, test))
    y = train["next_object_distance"]
    net = nn.Sequential(nn.Linear(x.shape[1], 512), nn.ReLU(), nn.Linear(512, 512), nn.ReLU(), nn.Linear(512, 20))
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    epochs = a.epochs
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    for _ in range(epochs):
        for rows in torch.randperm(len(x)).split(256):
            loss = (net(x[rows]) - y[rows]).square().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        sched.step()
    with torch.no_grad():
        pred = norm.destandardize("distance", net(xt)).clamp(0, OBJECT_DISTANCE_CLIP).min(-1).values.numpy()
    after = norm.destandardize("distance", test["next_object_distance"]).min(-1).values.numpy()
    before = norm.destandardize("distance", test["object_distance"]).min(-1).values.numpy()
    res, onset = by_distance(pred, after), (after < TOUCH) & (before >= TOUCH)
    bins = "; ".join(f"{b['bin']} {b['n']} at {b['pred_mean'] * 100:.2f} cm" for b in res["bins"] if b["n"])
    corr = "n/a" if res["corr"] is None else f"{res['corr']:.2f}"
    onsets = (("n/a", "n/a") if not onset.any()
              else (f"{pred[onset].mean() * 100:.2f}", f"{before[onset].mean() * 100:.2f}"))
    print(f"MLP on {', '.join(features)}: corr {corr}, rmse {res['rmse_m'] * 100:.2f} cm; {bins}; "
          f"onsets {int(onset.sum())} at {onsets[0]} cm (clear before: {onsets[1]} cm)")
