"""report.md's table of each case beside the baselines: the contact metrics of every trial's test_metrics.json
(where a trial's own run folder holds it), mean ± sample std over seeds, with the training time per trial.
Proprioception's RMSE is one column per unit group of the robot's channels (vtp.model.metrics); the pooled one
only where no trial and no baseline reports the groups."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from vtp.core.cases import CASE_LABELS
from vtp.core.filenames import TEST_METRICS
from vtp.core.layout import unit_group_name
from vtp.model.metrics import unit_rmse_keys
from vtp.study.summary import case_order

POOLED = "test/rmse_proprio"
# (metric in test_metrics.json, column, digits); proprio's pooled RMSE gives way to its unit groups (columns())
COLUMNS = ((POOLED, "proprio RMSE (pooled over its units)", 4), ("test/rmse_force", "force RMSE (N)", 4),
           ("test/force_rmse_object_onset", "force, object onset (N)", 4),
           ("test/contact_auroc_onset", "contact-onset AUROC", 3), ("test/rmse_flow", "flow RMSE (px)", 3),
           ("test/baseline_rmse_flow", "zero flow (px)", 3))
BASELINE_ROWS = ("persistence", "ridge", "mlp", "mlp_velocity", "privileged_mlp_velocity", "hgb_blind_velocity",
                 "hgb_privileged_velocity")


def columns(keys) -> list[tuple[str, str, int]]:
    """COLUMNS for metric names ``keys`` (test_metrics.json's): proprio's pooled column replaced by one column per
    unit group among them, in the order of their names."""
    groups = sorted(dict(unit_rmse_keys(keys, prefix="test/")).items())
    proprio = [(key, f"{unit_group_name('proprio', unit)} RMSE ({unit})", 4)
               for key, unit in groups]
    return [c for column in COLUMNS for c in (proprio or [column] if column[0] == POOLED else [column])]


def _metrics(row: dict) -> dict:
    path = Path(row.get("run_dir") or ".") / TEST_METRICS
    return json.loads(path.read_text()) if row.get("run_dir") and path.is_file() else {}


def case_cells(rows: list[dict]) -> list[dict]:
    """Per (case, latent size): n trials, mean/std of each of the columns' metrics, mean training minutes."""
    cells, read = [], [(r, _metrics(r)) for r in rows]
    keys = columns({k for _, m in read for k in m})
    for case in case_order({r["case"] for r in rows}):
        for latent in sorted({r["latent_dim"] for r in rows if r["case"] == case and r["latent_dim"] is not None}):
            group = [r for r in rows if r["case"] == case and r["latent_dim"] == latent]
            metrics = [m for r, m in read if r["case"] == case and r["latent_dim"] == latent]
            cell = {"case": case, "latent_dim": latent, "n": len(group)}
            for key, _, _ in keys:
                values = np.array([m[key] for m in metrics if isinstance(m.get(key), (int, float))
                                   and math.isfinite(m[key])], dtype=float)
                std = float(values.std(ddof=1)) if len(values) > 1 else None
                cell[key] = (float(values.mean()), std) if len(values) else None
            seconds = [r["seconds"] for r in group if r.get("seconds")]
            cell["minutes"] = float(np.mean(seconds)) / 60 if seconds else None
            cells.append(cell)
    return cells


def beside_markdown(cells: list[dict], baselines: dict | None) -> str:
    held = {k for cell in cells for k, v in cell.items() if v is not None}
    shown = [c for c in columns(held) if any(cell.get(c[0]) is not None for cell in cells)]
    head = ["model", "seeds", "minutes per trial", *[name for _, name, _ in shown]]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    models = (baselines or {}).get("models", {})
    for name in BASELINE_ROWS:
        spec = models.get(name)
        if spec is None:
            continue
        m = spec["metrics"]
        cells_ = [f"{m[k.removeprefix('test/')]:.{d}f}" if isinstance(m.get(k.removeprefix("test/")), (int, float))
                  else "" for k, _, d in shown]
        lines.append(f"| {spec['label']} ({spec['features']}) | | |" + "".join(f" {c} |" for c in cells_))
    for cell in cells:
        minutes = "–" if cell["minutes"] is None else f"{cell['minutes']:.{1 if cell['minutes'] < 10 else 0}f}"
        label = f"vtp {cell['case']} ({CASE_LABELS.get(cell['case'], cell['case'])}), latent {cell['latent_dim']}"
        lines.append(f"| {label} | {cell['n']} | {minutes} |"
                     + "".join(f" {_mean_std(cell[k], d)} |" for k, _, d in shown))
    return "\n".join(lines)


def _mean_std(value: tuple[float, float | None] | None, digits: int) -> str:
    if value is None:
        return "–"
    mean, std = value
    return f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if std is not None else "")
