"""The distance head on data/control's test split: with the sample's own frame (lag 0) and with its episode's
frame from 1 step before (lag 1, as a rollout's first fed-back step sees it); bins of the finger's least
distance, and the onsets (touching now, 2 mm or more clear a step before).

    python docs/results/control/foresight/distance_on_test.py CKPT [CKPT ...] [--data data/control]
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
                     keys=["vision", "proprio", "velocity", "action", "object_distance"])
dm.setup()
t = dm.held("test")
ep, st = t["episode"], t["step"]
ok = torch.zeros(len(ep), dtype=torch.bool)
ok[1:] = (ep[1:] == ep[:-1]) & (st[1:] == st[:-1] + 1)
rows = torch.nonzero(ok).squeeze(1)
for path in a.ckpt:
    module = load_model(path).eval()
    norm = module.normalization()
    for lag in (0, 1):
        pred, true, before = [], [], []
        with torch.no_grad():
            for i in range(0, len(rows), 500):
                r = rows[i:i + 500]
                b = {k: t[k][r] for k in ("vision", "proprio", "velocity", "action", "object_distance")}
                b["vision"] = t["vision"][r - lag]
                b = dm.on_after_batch_transfer(b, 0)
                mu, _ = module.model.encode(b)
                d = norm.destandardize("distance", module.model.distance_head(mu)).clamp_min(0)
                pred.append(d.min(-1).values.numpy())
                true.append(t["object_distance"][r].float().min(-1).values.numpy())
                before.append(t["object_distance"][r - 1].float().min(-1).values.numpy())
        p, y, yb = map(np.concatenate, (pred, true, before))
        res = by_distance(p, y)
        onset = (y < 0.002) & (yb >= 0.002)
        corr = "n/a" if res["corr"] is None else f"{res['corr']:.2f}"
        print(f"{path} lag {lag}: corr {corr}, rmse {res['rmse_m']*100:.2f} cm; "
              f"touching {res['bins'][0]['n']} at {cm(res['bins'][0]['pred_mean'])} cm; "
              f"1-3 cm at {cm(res['bins'][2]['pred_mean'])}; "
              f"onsets {onset.sum()} at {cm(p[onset].mean() if onset.any() else None)} cm")
