"""A study's COMPLETE trials as rows, and their statistics per (modality case, latent size) over seeds."""

from __future__ import annotations

import math

import numpy as np
import optuna
from optuna.trial import TrialState

from vtp.core.cases import CASES, case_name

METRICS = ("test/rmse_proprio", "test/rmse_force", "test/baseline_rmse_proprio", "test/baseline_rmse_force",
           "test/rmse_flow", "test/baseline_rmse_flow", "mi_encoded", "mi_conditioned", "mi_gain_percent")
MI_EPS = 1e-12  # an encoded MI at or below this gives no finite gain


def trial_rows(study: optuna.Study) -> list[dict]:
    """One dict per COMPLETE trial: case, latent size, seed and the recorded metrics (None where absent)."""
    rows = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        attrs, params = t.user_attrs, t.params
        case = attrs.get("modality") or params.get("modality")
        if case is None and "inputs" in attrs:
            case = case_name(attrs["inputs"], attrs["outputs"])
        latent = attrs.get("latent_dim", params.get("model.init_args.network.latent_dim"))
        timed = t.datetime_start and t.datetime_complete
        seconds = (t.datetime_complete - t.datetime_start).total_seconds() if timed else None
        row = {"trial": t.number, "case": case or "?", "latent_dim": None if latent is None else int(latent),
               "seconds": seconds,
               "seed": attrs.get("seed", params.get("seed_everything")), "run_dir": attrs.get("run_dir", ""),
               "checkpoint": attrs.get("checkpoint", "")}
        for key in METRICS:
            value = attrs.get(key)
            row[key] = float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None
        rows.append(row)
    return rows


def _stats(values: list) -> dict:
    v = np.array([x for x in values if x is not None], dtype=float)
    if not len(v):
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else None,
            "min": float(v.min()), "max": float(v.max()), "n": int(len(v))}


def case_order(cases) -> list[str]:
    return [c for c in CASES if c in cases] + sorted(c for c in cases if c not in CASES)


def summarize(rows: list[dict]) -> list[dict]:
    """Per (case, latent size): the seeds and trials, and mean / std / min / max / n of each metric."""
    out = []
    cases = case_order({r["case"] for r in rows})
    for case in cases:
        for latent in sorted({r["latent_dim"] for r in rows if r["case"] == case and r["latent_dim"] is not None}):
            group = [r for r in rows if r["case"] == case and r["latent_dim"] == latent]
            cell = {"case": case, "latent_dim": latent, "n_trials": len(group),
                    "seeds": sorted({r["seed"] for r in group if r["seed"] is not None}),
                    "trials": [r["trial"] for r in group]}
            cell.update({key: _stats([r[key] for r in group]) for key in METRICS})
            enc, cond = cell["mi_encoded"]["mean"], cell["mi_conditioned"]["mean"]
            cell["gain_of_means_percent"] = (100.0 * (cond - enc) / enc
                                             if enc is not None and cond is not None and enc > MI_EPS else None)
            out.append(cell)
    return out


def find_cell(summary: list[dict], case: str, latent: int) -> dict | None:
    return next((c for c in summary if c["case"] == case and c["latent_dim"] == latent), None)
