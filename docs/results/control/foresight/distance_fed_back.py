"""The rollout's one-step distance on data/control's test split: from sample t, the model predicts proprio at
t+1; the head then reads the encoded latent of (frame t, proprio t+1, its change) and is scored against the
measured distance at t+1 (the next sample's), as LearnedModel's rollout computes it. Proprio t+1 is the
model's prediction, the measured one, or one of each for the finger's 20 joints and the arm's 3.

    python docs/results/control/foresight/distance_fed_back.py CKPT [CKPT ...] [--data data/control]
"""
import argparse

import numpy as np
import torch

from vtp.control.diagnostics import by_distance
from vtp.data import ShardDataModule
from vtp.inference.loading import load_model


def cm(metres) -> str:
    """Centimetres to two places; n/a where there is nothing to average (a bin or onsets without samples)."""
    return "n/a" if metres is None or not np.isfinite(metres) else f"{metres * 100:.2f}"


p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("ckpt", nargs="+")
p.add_argument("--data", default="data/control", help="the `vtp data` folder whose test split to score (%(default)s)")
a = p.parse_args()
torch.set_num_threads(1)
dm = ShardDataModule(a.data, batch_size=500, in_memory=True,
                     keys=["vision", "proprio", "velocity", "action", "object_distance", "next_proprio"])
dm.setup()
t = dm.held("test")
ep, st = t["episode"], t["step"]
nxt = torch.zeros(len(ep), dtype=torch.bool)
nxt[:-1] = (ep[1:] == ep[:-1]) & (st[1:] == st[:-1] + 1)
rows = torch.nonzero(nxt).squeeze(1)
for path in a.ckpt:
    module = load_model(path).eval()
    norm, cvae = module.normalization(), module.model
    for feed in ("predicted", "predicted finger, measured arm", "measured finger, predicted arm", "measured"):
        pred, true, now = [], [], []
        with torch.no_grad():
            for i in range(0, len(rows), 500):
                r = rows[i:i + 500]
                keys = ("vision", "proprio", "velocity", "action", "next_proprio")
                b = dm.on_after_batch_transfer({k: t[k][r] for k in keys}, 0)
                mu, _ = cvae.encode(b)
                out = cvae.decode(cvae.condition(mu, b["action"]), b)
                p1 = {"predicted": out["proprio"], "measured": b["next_proprio"],
                      "predicted finger, measured arm":
                          torch.cat([out["proprio"][:, :20], b["next_proprio"][:, 20:]], 1),
                      "measured finger, predicted arm":
                          torch.cat([b["next_proprio"][:, :20], out["proprio"][:, 20:]], 1)}[feed]
                s1 = {"vision": b["vision"], "proprio": p1, "velocity": p1 - b["proprio"]}
                mu1, _ = cvae.encode(s1)
                d = norm.destandardize("distance", cvae.distance_head(mu1)).clamp_min(0)
                pred.append(d.min(-1).values.numpy())
                true.append(t["object_distance"][r + 1].float().min(-1).values.numpy())
                now.append(t["object_distance"][r].float().min(-1).values.numpy())
        p, y, y0 = map(np.concatenate, (pred, true, now))
        res = by_distance(p, y)
        onset = (y < 0.002) & (y0 >= 0.002)
        corr = "n/a" if res["corr"] is None else f"{res['corr']:.2f}"
        print(f"{path} {feed} proprio t+1: corr {corr}, rmse {res['rmse_m']*100:.2f} cm; "
              f"touching {res['bins'][0]['n']} at {cm(res['bins'][0]['pred_mean'])} cm; "
              f"onsets {onset.sum()} at {cm(p[onset].mean() if onset.any() else None)} cm")
