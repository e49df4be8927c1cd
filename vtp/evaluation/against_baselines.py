"""A model's test metrics beside the baselines of its data folder (`vtp baselines` writes baselines.json).

Used by `vtp baselines` (baselines.md), `vtp fit --test_after_fit true` / `vtp test` (printed after the
RMSE table) and `vtp report`. Metric names are those of vtp.model.contact_metrics, without the stage prefix.

The gap share puts a vision model on the scale that the blind and the privileged baselines span: 0% is
what proprioception and action alone give (the blind baseline), 100% is what the boxes' true state adds
(the privileged one); (blind - model) / (blind - privileged) for force RMSE, (model - blind) / (privileged -
blind) for contact-onset AUROC.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from vtp.model.contact_metrics import PARTNER_REGIMES, REGIMES

BASELINES_FILE = "baselines.json"
NO_PARTNER = "per-partner metrics need a schema-2 dataset (object_force.npy, next_object_force.npy)"
REGIME_LABELS = {"free": "free", "sustained": "sustained", "onset": "onset", "release": "release",
                 "object": "object", "ground": "ground only", "object_onset": "object onset"}
# gap name -> metric; an RMSE gap closes downwards, an AUROC gap upwards
GAPS = {"force_rmse": "rmse_force", "force_rmse_object_onset": "force_rmse_object_onset",
        "contact_auroc_onset": "contact_auroc_onset"}
MIN_GAP = {"force_rmse": 1e-6, "force_rmse_object_onset": 1e-6, "contact_auroc_onset": 1e-3}  # below: no gap


def load_baselines(root: str | Path | None) -> dict | None:
    """baselines.json of a data folder, or None where there is none."""
    if root is None:
        return None
    path = Path(root) / BASELINES_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def _cell(metrics: dict, key: str, digits: int = 4) -> str:
    value = metrics.get(key)
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _rows(baselines: dict | None, model: tuple[str, dict] | None) -> list[tuple[str, str, dict, str]]:
    """(label, features, metrics, kind) of each row: the baselines, then the model."""
    rows = []
    for spec in (baselines or {}).get("models", {}).values():
        rows.append((spec["label"], spec["features"], spec["metrics"], spec["kind"]))
    if model is not None:
        rows.append(("**this model**", model[0], model[1], "model"))
    return rows


def has_partner(*metric_sets: dict) -> bool:
    return any(f"n_{PARTNER_REGIMES[0]}" in m for m in metric_sets)


def tables(baselines: dict | None, model: tuple[str, dict] | None = None) -> str:
    """Markdown: force RMSE by regime (regressors and the model), then contact prediction at t+1 (all rows);
    ``model``: (its inputs, its metrics) for a last row."""
    rows = _rows(baselines, model)
    partner = has_partner(*(m for _, _, m, _ in rows))
    regimes = REGIMES + (PARTNER_REGIMES if partner else ())
    head = ["model", "features", "proprio RMSE", "force RMSE", *[f"force, {REGIME_LABELS[r]}" for r in regimes]]
    lines = ["Force RMSE at t+1 by contact regime (N; proprio in rad and m, pooled):", "",
             "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for label, features, m, kind in rows:
        if kind == "classifier":
            continue
        cells = [label, features, _cell(m, "rmse_proprio"), _cell(m, "rmse_force"),
                 *[_cell(m, f"force_rmse_{r}") for r in regimes]]
        lines.append("| " + " | ".join(cells) + " |")
    counts = next((m for _, _, m, _ in rows if "n_free" in m), None)
    if counts:
        lines += ["", "Test samples per regime: " + ", ".join(
            f"{REGIME_LABELS[r]} {int(counts[f'n_{r}'])}" for r in regimes if f"n_{r}" in counts) + "."]
    if not partner:
        lines += ["", f"No object / ground split: {NO_PARTNER}."]
    head = ["model", "features", "precision", "recall", "F1", "AUROC",
            "onset precision", "onset recall", "onset F1", "onset AUROC"]
    lines += ["", "Contact at t+1 (any link above the contact threshold); onset: on the samples free of contact at t:",
              "", "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for label, features, m, _ in rows:
        cells = [label, features, *[_cell(m, f"contact_{s}", 3) for s in ("precision", "recall", "f1", "auroc")],
                 *[_cell(m, f"contact_{s}_onset", 3) for s in ("precision", "recall", "f1", "auroc")]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def gap_shares(baselines: dict, model: dict, velocity: bool = False) -> dict[str, dict]:
    """Per gap (force_rmse, contact_auroc_onset): the blind and privileged baselines' values, the model's and
    the share of the gap it closes (None where a value is missing or the gap is below MIN_GAP). ``velocity``:
    a model given velocity, put between the baselines given it too (where baselines.json has them)."""
    out = {}
    pairs = baselines.get("gap_velocity") if velocity and "gap_velocity" in baselines else baselines.get("gap", {})
    for gap, (blind_name, privileged_name) in pairs.items():
        key = GAPS[gap]
        models = baselines["models"]
        blind = models.get(blind_name, {}).get("metrics", {}).get(key)
        privileged = models.get(privileged_name, {}).get("metrics", {}).get(key)
        ours = model.get(key)
        share = None
        if None not in (blind, privileged, ours) and all(map(math.isfinite, (blind, privileged, ours))):
            lower_better = gap.startswith("force_rmse")
            width = (blind - privileged) if lower_better else (privileged - blind)
            if width > MIN_GAP[gap]:
                share = ((blind - ours) if lower_better else (ours - blind)) / width
        out[gap] = {"metric": key, "blind": blind_name, "privileged": privileged_name, "blind_value": blind,
                    "privileged_value": privileged, "model_value": ours, "share": share}
    return out


def gap_lines(shares: dict[str, dict], baselines: dict) -> list[str]:
    labels = {name: spec["label"] for name, spec in baselines["models"].items()}
    lines = []
    for g in shares.values():
        values = f"{labels.get(g['blind'], g['blind'])} {_cell(g, 'blind_value')}, " \
                 f"{labels.get(g['privileged'], g['privileged'])} {_cell(g, 'privileged_value')}, " \
                 f"this model {_cell(g, 'model_value')}"
        if g["share"] is None:
            why = "a value is missing" if None in (g["blind_value"], g["privileged_value"], g["model_value"]) \
                else "the privileged baseline is no better than the blind one: no gap to close"
            lines.append(f"- {g['metric']}: gap share – ({why}; {values})")
        else:
            lines.append(f"- {g['metric']}: the model closes {100 * g['share']:.0f}% of the blind → privileged gap "
                         f"({values})")
    return lines


def test_comparison(metrics: dict, root: str | Path | None, inputs: list[str]) -> tuple[str, dict]:
    """After `vtp test`: the contact tables with the baselines of ``root`` when it has baselines.json, and for
    a vision model the gap shares; returns the text and the derived numbers (``gap_share/...``)."""
    model = {k.removeprefix("test/"): v for k, v in metrics.items() if k.startswith("test/")}
    if "n_free" not in model and "contact_f1" not in model:
        return "", {}
    label = ", ".join([*inputs, "action"])
    baselines = load_baselines(root)
    text = ["", tables(baselines, (label, model))]
    derived = {}
    if baselines is None:
        text += ["", f"No {BASELINES_FILE} in {root}: `vtp baselines --data {root}` fits the baselines to compare with."]
    else:
        n_test, n_model = baselines.get("n_test"), sum(model.get(f"n_{r}", 0) for r in REGIMES)
        if n_test is not None and n_model and int(n_model) != int(n_test):
            text += ["", f"Careful: the baselines were scored on {n_test} test samples, this model on {int(n_model)}."]
        if "vision" in inputs:
            shares = gap_shares(baselines, model, velocity="velocity" in inputs)
            text += ["", "Share of the blind → privileged gap this vision model closes (0%: blind, 100%: privileged):",
                     *gap_lines(shares, baselines)]
            derived = {f"gap_share/{gap}": g["share"] for gap, g in shares.items() if g["share"] is not None}
    return "\n".join(text + [""]), derived
