"""The next-distance head on data/control's test split, as a planner's rollout reads it.

Step 1: from sample t (its own frame, proprio, velocity) and the action executed, the head predicts each link's
distance at t+1, scored against the next sample's measured distance. Step 2: the model's predicted proprio at
t+1 is fed back (velocity its predicted change, frame t held), and with the action executed at t+1 the head
predicts the distance at t+2, as LearnedModel's rollout does from its second step on. Bins of the finger's
least measured distance, and the onsets: touching (< 2 mm) after the step, 2 mm or more clear before it.

    python docs/results/control/next_distance/next_distance_on_test.py CKPT [CKPT ...] [--data data/control]
"""
import argparse
import sys

import numpy as np
import torch

from vtp.control.diagnostics import by_distance
from vtp.data import ShardDataModule
from vtp.inference.loading import load_model

KEYS = ["vision", "proprio", "velocity", "action", "object_distance", "next_object_distance"]
TOUCH = 0.002  # m

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("ckpt", nargs="+")
p.add_argument("--data", default="data/control", help="the `vtp data` folder whose test split to score (%(default)s)")
a = p.parse_args()
torch.set_num_threads(1)
dm = ShardDataModule(a.data, batch_size=500, in_memory=True, keys=KEYS)
dm.setup()
t = dm.held("test")
ep, st = t["episode"], t["step"]
follows = (ep[1:] == ep[:-1]) & (st[1:] == st[:-1] + 1)
two = torch.zeros(len(ep), dtype=torch.bool)  # rows with two more steps in their episode
two[:-2] = follows[:-1] & follows[1:]
rows = torch.nonzero(two).squeeze(1)
least = t["object_distance"].float().min(-1).values


def cm(metres) -> str:
    """Centimetres to two places; n/a where there is nothing to average (no onsets)."""
    return "n/a" if metres is None or not np.isfinite(metres) else f"{metres * 100:.2f}"


def report(name: str, pred: np.ndarray, after: np.ndarray, before: np.ndarray) -> None:
    res = by_distance(pred, after)
    onset = (after < TOUCH) & (before >= TOUCH)
    bins = "; ".join(f"{b['bin']} {b['n']} at {b['pred_mean'] * 100:.2f} cm" for b in res["bins"] if b["n"])
    corr = "n/a" if res["corr"] is None else f"{res['corr']:.2f}"
    print(f"  {name}: corr {corr}, rmse {res['rmse_m'] * 100:.2f} cm; {bins}; "
          f"onsets {int(onset.sum())} at {cm(pred[onset].mean() if onset.any() else None)} cm "
          f"(clear before: {cm(before[onset].mean() if onset.any() else None)} cm)")


for path in a.ckpt:
    module = load_model(path).eval()
    norm, cvae = module.normalization(), module.model
    if cvae.next_distance_head is None:
        sys.exit(f"{path}: no next-distance head (--model.init_args.network.heads.next_distance_weight)")
    one, second = [], []
    with torch.no_grad():
        for i in range(0, len(rows), 500):
            r = rows[i:i + 500]
            b = dm.on_after_batch_transfer({k: t[k][r] for k in KEYS}, 0)
            mu, _ = cvae.encode(b)
            c = cvae.condition(mu, b["action"])
            one.append(norm.distance_m(cvae.next_distance_head(c)).min(-1).values.numpy())
            fed = {"vision": b["vision"], "proprio": cvae.decode(c, b)["proprio"]}
            fed["velocity"] = fed["proprio"] - b["proprio"]
            nxt = dm.on_after_batch_transfer({"action": t["action"][r + 1]}, 0)
            c2 = cvae.condition(cvae.encode(fed)[0], nxt["action"])
            second.append(norm.distance_m(cvae.next_distance_head(c2)).min(-1).values.numpy())
    print(path)
    report("step 1 (distance at t+1)", np.concatenate(one), least[rows + 1].numpy(), least[rows].numpy())
    report("step 2 (fed back, frame held; distance at t+2)", np.concatenate(second), least[rows + 2].numpy(),
           least[rows + 1].numpy())
