"""A model's test metrics beside the baselines of its data folder (`vtp baselines` writes baselines.json).

Used by `vtp baselines` (baselines.md), `vtp fit --test_after_fit true` / `vtp test` (printed after the
RMSE table) and `vtp report`. Metric names are those of vtp.model.contact_metrics, without the stage prefix.

The gap share puts a vision model on the scale that the blind and the privileged baselines span: 0% is
what proprioception and action alone give (the blind baseline), 100% is what the boxes' true state adds
(the privileged one); (blind - model) / (blind - privileged) for force RMSE, (model - blind) / (privileged -
blind) for contact-onset AUROC. A share is only given where the privileged baseline is ahead of the blind one by
MIN_GAP (an RMSE by 1% of the blind one's, an AUROC by 0.01): over a narrower gap it is a ratio of noise.

After a test, ``headline`` says in words where the model stands on each RMSE: against the best blind
baseline (the regressors that get no box state) and the best privileged one.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from vtp.core.filenames import BASELINES as BASELINES_FILE
from vtp.core.layout import unit_group_name
from vtp.model.contact_metrics import PARTNER_REGIMES, REGIMES
from vtp.model.metrics import unit_rmse_keys

PARTNER_FILES = "object_force.npy, next_object_force.npy"  # the force's part from the boxes, and at t+1
REGIME_LABELS = {"free": "free", "sustained": "sustained", "onset": "onset", "release": "release",
                 "object": "object", "ground": "ground only", "object_onset": "object onset"}
# gap name -> metric; an RMSE gap closes downwards, an AUROC gap upwards
GAPS = {"force_rmse": "rmse_force", "force_rmse_object_onset": "force_rmse_object_onset",
        "contact_auroc_onset": "contact_auroc_onset"}
# the privileged baseline's least lead over the blind one for a share: a fraction of the blind RMSE, AUROC points
MIN_GAP = {"force_rmse": 0.01, "force_rmse_object_onset": 0.01, "contact_auroc_onset": 0.01}
GAP_WORDS = {"rmse_force": "next-force RMSE", "force_rmse_object_onset": "next-force RMSE at object onsets",
             "contact_auroc_onset": "contact-onset AUROC"}


def no_partner(baselines: dict | None = None) -> str:
    """Why the metrics are not split by contact partner: the data (those of ``baselines``, baselines.json's) do not
    record the split, as our simulator's do."""
    return f"the data do not split the force by contact partner ({PARTNER_FILES}, as our simulator records them)"


def proprio_columns(*metric_sets: dict) -> list[tuple[str, str, str]]:
    """(metric, its label, its unit) of each proprio RMSE the tables show: one per unit group
    (vtp.model.metrics), in the order the metrics hold them; the pooled one only where no set has groups (a
    baselines.json written before vtp reported them)."""
    groups = unit_rmse_keys(dict.fromkeys(k for m in metric_sets for k in m))
    if groups:
        return [(key, unit_group_name("proprio", unit), unit) for key, unit in groups]
    return [("rmse_proprio", "proprio", "pooled over its units")]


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
    """Markdown: proprio RMSE per unit and force RMSE by regime (regressors and the model), then contact
    prediction at t+1 (all rows); ``model``: (its inputs, its metrics) for a last row."""
    rows = _rows(baselines, model)
    partner = has_partner(*(m for _, _, m, _ in rows))
    regimes = REGIMES + (PARTNER_REGIMES if partner else ())
    proprio = proprio_columns(*(m for _, _, m, kind in rows if kind != "classifier"))
    head = ["model", "features", *[f"{label} RMSE ({unit})" for _, label, unit in proprio], "force RMSE (N)",
            *[f"force, {REGIME_LABELS[r]}" for r in regimes]]
    lines = ["RMSE at t+1: proprio per unit, force by contact regime (N):", "",
             "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for label, features, m, kind in rows:
        if kind == "classifier":
            continue
        cells = [label, features, *[_cell(m, key) for key, _, _ in proprio], _cell(m, "rmse_force"),
                 *[_cell(m, f"force_rmse_{r}") for r in regimes]]
        lines.append("| " + " | ".join(cells) + " |")
    counts = next((m for _, _, m, _ in rows if "n_free" in m), None)
    if counts:
        lines += ["", "Test samples per regime: " + ", ".join(
            f"{REGIME_LABELS[r]} {int(counts[f'n_{r}'])}" for r in regimes if f"n_{r}" in counts) + "."]
    if not partner:
        lines += ["", f"No object / ground split: {no_partner(baselines)}."]
    head = ["model", "features", "precision", "recall", "F1", "AUROC",
            "onset precision", "onset recall", "onset F1", "onset AUROC"]
    lines += ["", "Contact at t+1 (any sensor above the contact threshold); "
              "onset: on the samples free of contact at t:",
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
            if width >= MIN_GAP[gap] * (blind if lower_better else 1.0):
                share = ((blind - ours) if lower_better else (ours - blind)) / width
        out[gap] = {"metric": key, "blind": blind_name, "privileged": privileged_name, "blind_value": blind,
                    "privileged_value": privileged, "model_value": ours, "share": share}
    return out


def _named(spec: dict) -> str:
    """A baseline as the table names it: its label on its features (the MLPs appear with and without velocity)."""
    return spec["label"] if spec["features"] in ("", "–") else f"{spec['label']} on {spec['features']}"


def gap_lines(shares: dict[str, dict], baselines: dict) -> list[str]:
    """One line per gap, in words: the model's value and the share of the gap it closes, or why there is none."""
    names = {name: _named(spec) for name, spec in baselines["models"].items()}
    lines = []
    for gap, g in shares.items():
        what = GAP_WORDS.get(g["metric"], g["metric"])
        blind = f"{names.get(g['blind'], g['blind'])}: {_cell(g, 'blind_value')}"
        privileged = f"{names.get(g['privileged'], g['privileged'])}: {_cell(g, 'privileged_value')}"
        ours = _cell(g, "model_value")
        if None in (g["blind_value"], g["privileged_value"], g["model_value"]):
            lines.append(f"- {what}: no share, a value is missing ({blind}; {privileged}; this model {ours})")
        elif g["share"] is None:
            lower_better = gap.startswith("force_rmse")
            ahead = (g["blind_value"] - g["privileged_value"]) if lower_better else \
                (g["privileged_value"] - g["blind_value"])
            least = f"{100 * MIN_GAP[gap]:.0f}%" if lower_better else f"{MIN_GAP[gap]:.2f}"
            how = f"ahead of the blind one by less than {least}" if ahead > 0 else "no better than the blind one"
            lines.append(f"- {what}: no share: the box state does not help the baselines on this data, the privileged "
                         f"baseline is {how} ({privileged} against {blind}); this model {ours}")
        else:
            share = g["share"]
            where = ("beyond the privileged baseline" if share > 1 else
                     "behind the blind baseline" if share < 0 else
                     "of the way from the blind to the privileged baseline")
            lines.append(f"- {what}: this model {ours}, {100 * abs(share) if share < 0 else 100 * share:.0f}% {where} "
                         f"({blind} to {privileged})")
    return lines


def _best(baselines: dict, key: str, privileged: bool) -> tuple[str, float] | None:
    """(name, value) of the regressor with the lowest ``key`` among the blind or the privileged ones."""
    best = None
    for name, spec in (baselines or {}).get("models", {}).items():
        value = spec["metrics"].get(key)
        if spec["kind"] != "regressor" or ("privileged" in name) != privileged or value is None \
                or not math.isfinite(value):
            continue
        if best is None or value < best[1]:
            best = (_named(spec), value)
    return best


def headline(baselines: dict, model: dict) -> list[str]:
    """The model's next-force RMSE and next-proprio RMSE of each unit group in words: how far below (better) or
    above (worse) the best blind baseline and the best privileged one it is, in % of theirs."""
    lines = []
    said_of = [("rmse_force", "next force", " N")]
    said_of += [(key, f"next {unit_group_name('proprio', unit)}", f" {unit}")
                for key, unit in unit_rmse_keys(model)]
    for key, what, unit in said_of:
        ours = model.get(key)
        if ours is None or not math.isfinite(ours):
            continue
        said = []
        for privileged, kind in ((False, "blind baseline"), (True, "privileged one")):
            best = _best(baselines, key, privileged)
            if best is not None:
                change = 100 * (ours - best[1]) / best[1]
                said.append(f"{abs(change):.1f}% {'below' if change < 0 else 'above'} the best {kind} "
                            f"({best[0]}: {best[1]:.4f}{unit})")
        if said:
            lines.append(f"- {what}: {ours:.4f}{unit}, " + " and ".join(said))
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
        text += ["", f"No {BASELINES_FILE} in {root}: `vtp baselines --data {root}` "
                 "fits the baselines to compare with."]
    else:
        n_test, n_model = baselines.get("n_test"), sum(model.get(f"n_{r}", 0) for r in REGIMES)
        if n_test is not None and n_model and int(n_model) != int(n_test):
            text += ["", f"Careful: the baselines were scored on {n_test} test samples, this model on {int(n_model)}."]
        shares = gap_shares(baselines, model, velocity="velocity" in inputs) if "vision" in inputs else {}
        if shares:  # none where the data give no privileged baselines (baselines.json's privileged_skipped)
            text += ["", "Share of the blind → privileged gap this vision model closes: how much of what the boxes' "
                     "true state adds to a baseline it gets from the camera (0%: the blind baseline, 100%: the "
                     "privileged one):", *gap_lines(shares, baselines)]
            derived = {f"gap_share/{gap}": g["share"] for gap, g in shares.items() if g["share"] is not None}
        said = headline(baselines, model)
        if said:
            kinds = "" if baselines.get("privileged_skipped") else \
                "; blind: no box state; privileged: given the boxes' true state too"
            text += ["", f"This model's RMSE against the best baselines on the same test split (below: better{kinds}):",
                     *said]
    return "\n".join(text + [""]), derived
