"""Where the learned planner's model fails: its error along the trajectories it executed.

From each step t of each learned-planner episode, the model rolls out the actions that were actually executed next (t ..
t+k-1, open loop, predicted proprioception fed back) and its force for the task (the chosen link's for touch, the
largest link's for avoid) is compared with the force measured after step t+k, for k = 1..H: the model's error at each
depth of the planner's horizon, beside persistence (the force at t held). The k = 1 figures also score contact (above
the data's CONTACT_THRESHOLD_N) as a detector, and bin the predictions by the measured force (is the force the task
needs predicted where it happens?). Run along the reactive controller's trajectories too, they show what the model
predicts where the force is held in the band. A model with a variance head also gives each bin's mean predicted standard
deviation and, over all k = 1 steps, the mean squared error in predicted variances (1 where the head is calibrated). A
model with a distance head, on a scene that measures the distances, also gives the finger's least distance to the boxes
one step ahead, predicted against measured, binned by the measured (does the model see a box coming before it touches
it?).
"""

from __future__ import annotations

import numpy as np
import torch

from vtp.core.schema import CONTACT_THRESHOLD_N

CONTACT_N = CONTACT_THRESHOLD_N  # a link in contact: the definition the data and the metrics use


def _rmse(a, b) -> float | None:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2))) if len(a) else None


def by_force(
    pred: np.ndarray, true: np.ndarray, band: tuple[float, float], std: np.ndarray | None = None
) -> list[dict]:
    """The one-step predictions binned by the measured force: free, in contact below the task's band, in the
    band, above it (for avoid, the band is [0, limit]): each bin's samples and mean measured and predicted force,
    and with ``std`` its mean predicted standard deviation."""
    low, high = band
    edges = [("free", -np.inf, CONTACT_N)]
    if low > CONTACT_N:
        edges.append(("below the band", CONTACT_N, low))
    edges += [("in the band", max(low, CONTACT_N), high), ("above the band", high, np.inf)]
    rows = []
    for name, lo, hi in edges:
        m = (true > lo) & (true <= hi)
        rows.append({"bin": name, "range_N": [float(lo), float(hi)], "n": int(m.sum()),
                     "true_mean": float(true[m].mean()) if m.any() else None,
                     "pred_mean": float(pred[m].mean()) if m.any() else None})
        if std is not None:
            rows[-1]["pred_std_mean"] = float(std[m].mean()) if m.any() else None
    return rows


DISTANCE_BINS = (("touching (< 2 mm)", 0.0, 0.002), ("2 mm - 1 cm", 0.002, 0.01), ("1 - 3 cm", 0.01, 0.03),
                 ("3 - 10 cm", 0.03, 0.0999), ("10 cm or more (the clip)", 0.0999, np.inf))


def by_distance(pred: np.ndarray, true: np.ndarray) -> dict:
    """One-step predictions of the finger's least distance to the boxes (m) against the measured: their
    correlation and RMSE, and per bin of the measured distance its samples and mean measured and predicted."""
    bins = []
    for name, lo, hi in DISTANCE_BINS:
        m = (true >= lo) & (true < hi)
        bins.append({"bin": name, "n": int(m.sum()), "true_mean": float(true[m].mean()) if m.any() else None,
                     "pred_mean": float(pred[m].mean()) if m.any() else None})
    corr = float(np.corrcoef(pred, true)[0, 1]) if len(true) > 1 and true.std() > 0 and pred.std() > 0 else None
    return {"n": len(true), "corr": corr, "rmse_m": _rmse(pred, true), "bins": bins}


def value_std(task, outcome) -> torch.Tensor | None:
    """[N, H]: the predicted standard deviation of the task's value: the chosen link's (touch), the link's of
    the largest predicted force (avoid); None without a variance head."""
    std = outcome.total_std()
    if std is None:
        return None
    link = getattr(task.cfg, "link", None)
    if link is not None:
        return std[..., link]
    return std.gather(-1, outcome.mean_force().argmax(-1, keepdim=True)).squeeze(-1)


def rollout_error(model, task, runs, horizon: int) -> dict:
    """{"k": [1..H], "rmse": [...], "rmse_persistence": [...], "rmse_contact": [...], "rmse_free": [...],
    "n": [...], "onset"...}: force errors (N) of the task's value, over every executed step of ``runs``."""
    pred = {k: [] for k in range(1, horizon + 1)}
    true = {k: [] for k in range(1, horizon + 1)}
    held = {k: [] for k in range(1, horizon + 1)}
    spread = []  # the one-step predicted standard deviations, with a variance head
    near_pred, near_true = [], []  # the finger's least distance to the boxes one step ahead, with a distance head
    for run in runs:
        steps = len(run.actions)
        measured = [float(task.value_of(r.force)) for r in run.readings]
        for t in range(steps):
            depth = min(horizon, steps - t)
            actions = torch.as_tensor(np.stack(run.actions[t:t + depth]))[None]
            out = model.rollout(run.readings[t], actions)
            values = task.value_of(out.mean_force()[0]).tolist()
            std = value_std(task, out)
            if std is not None:
                spread.append(float(std[0, 0]))
            if out.distance is not None and run.readings[t + 1].object_distance is not None:
                near_pred.append(float(out.mean_distance()[0, 0].min()))
                near_true.append(float(run.readings[t + 1].object_distance.min()))
            for k in range(1, depth + 1):
                pred[k].append(values[k - 1])
                true[k].append(measured[t + k])
                held[k].append(measured[t])
    out: dict = {"k": [], "n": [], "rmse": [], "rmse_persistence": [], "rmse_contact": [], "rmse_free": [],
                 "n_contact": []}
    for k in range(1, horizon + 1):
        if not true[k]:
            break
        p, y, h = np.array(pred[k]), np.array(true[k]), np.array(held[k])
        contact = y > CONTACT_N
        out["k"].append(k)
        out["n"].append(len(y))
        out["n_contact"].append(int(contact.sum()))
        out["rmse"].append(_rmse(p, y))
        out["rmse_persistence"].append(_rmse(h, y))
        out["rmse_contact"].append(_rmse(p[contact], y[contact]))
        out["rmse_free"].append(_rmse(p[~contact], y[~contact]))
    if true[1]:
        std = np.array(spread) if len(spread) == len(true[1]) else None
        out["by_force_k1"] = by_force(np.array(pred[1]), np.array(true[1]), task.band(), std)
        if std is not None:
            squared = (np.array(pred[1]) - np.array(true[1])) ** 2
            out["error_z2_k1"] = float(np.mean(squared / np.maximum(std, 1e-9) ** 2))
        p, y, h = np.array(pred[1]) > CONTACT_N, np.array(true[1]) > CONTACT_N, np.array(held[1]) > CONTACT_N
        onset = y & ~h
        if near_true:
            out["distance_k1"] = by_distance(np.array(near_pred), np.array(near_true))
        out["contact_k1"] = {
            "precision": float((p & y).sum() / max(p.sum(), 1)), "recall": float((p & y).sum() / max(y.sum(), 1)),
            "onsets": int(onset.sum()), "onsets_predicted": int((p & onset).sum()),
        }
    return out
