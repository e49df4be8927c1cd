"""`vtp baselines`: what a model must beat, fitted on the training split and scored on the test split.

    vtp baselines --data data/small [--out DIR] [--max_train N] [--train_shards N] [--mirror] [--seed 0]

Regressors of (proprio, action) -> (next_proprio, next_force), standardised with the dataset's own
statistics (dataset.json, vtp.data.normalization) and, like the model, predicting proprioception as a
change: persistence (s_t+1 = s_t), the training split's mean force, Ridge and an MLP (256, 256). Where the
samples record the scene's boxes (our simulator's meta.json), a *privileged* MLP also gets their true state
at t (size, mass and pose of the ``--boxes`` boxes nearest the arm's azimuth, in the arm's cylindrical frame)
and, where the data hold it, each sensor's distance to the nearest box (object_distance.npy): the upper
reference for what a camera could add. Contact at t+1 has classifiers of the same blind and privileged
features (HistGradientBoosting). Proprio's RMSE is given per unit group of the robot's layout
(vtp.model.metrics), beside the pooled one.

One box by default: with few training episodes, the state of every box lets the MLP tell the episodes apart
and memorise them, and early stopping, which holds out random samples of the same episodes, does not see
this (docs/results/recipe, "Smaller choices").

Every number comes from the model's own metric code (vtp.model.contact_metrics) in physical units.
Writes baselines.json and baselines.md into the data folder (or --out); `vtp test` and `vtp report`
print them beside a model.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable

import numpy as np

from vtp.core.layout import Layout
from vtp.core.schema import CONTACT_THRESHOLD_N
from vtp.data.datamodule import ShardDataModule
from vtp.data.mirror import require_symmetric
from vtp.evaluation.against_baselines import has_partner, no_partner, tables
from vtp.evaluation.baseline_features import (
    BOX_FEATURES,
    BOXES,
    DISTANCE,
    FEATURE_LABELS,
    PARTNER_ARRAYS,
    Features,
    no_box_state,
    read_split,
    subsample,
    with_mirror_images,
)
from vtp.model.contact_metrics import contact_metrics, in_contact
from vtp.model.metrics import rmse_by_unit

# which rows the gap share compares (see vtp.evaluation.against_baselines); the velocity pair for models given velocity
GAP = {"force_rmse": ("mlp", "privileged_mlp"), "force_rmse_object_onset": ("mlp", "privileged_mlp"),
       "contact_auroc_onset": ("hgb_blind", "hgb_privileged")}
GAP_VELOCITY = {"force_rmse": ("mlp_velocity", "privileged_mlp_velocity"),
                "force_rmse_object_onset": ("mlp_velocity", "privileged_mlp_velocity"),
                "contact_auroc_onset": ("hgb_blind_velocity", "hgb_privileged_velocity")}


# ----------------------------------------------------------------------------------------- scoring


def score(test: dict, layout: Layout, next_proprio: np.ndarray | None = None, next_force: np.ndarray | None = None,
          contact_score: np.ndarray | None = None, contact: np.ndarray | None = None) -> dict[str, float]:
    """The model's metrics of one baseline's test predictions (physical units), proprio's per unit group of the
    robot's ``layout`` too."""
    metrics = {}
    if next_proprio is not None:
        metrics["rmse_proprio"] = float(np.sqrt(np.mean((next_proprio.astype(np.float64) - test["next_proprio"]) ** 2)))
        metrics.update(rmse_by_unit(next_proprio, test["next_proprio"], "proprio", layout))
    if next_force is not None:
        metrics["rmse_force"] = float(np.sqrt(np.mean((next_force.astype(np.float64) - test["next_force"]) ** 2)))
    metrics.update(contact_metrics(test["force"], test["next_force"], next_force, test.get("object_force"),
                                   test.get("next_object_force"), score=contact_score, predicted=contact))
    return metrics


def _regressor(name: str, seed: int):
    from sklearn.linear_model import Ridge
    from sklearn.neural_network import MLPRegressor

    if name == "ridge":
        return Ridge(alpha=1.0)
    # alpha: L2 in standardised units, stronger than sklearn's 1e-4 (docs/results/recipe, "Smaller choices")
    return MLPRegressor(hidden_layer_sizes=(256, 256), alpha=1.0, early_stopping=True, random_state=seed, max_iter=200)


def _classifier(x: np.ndarray, y: np.ndarray, seed: int) -> Callable[[np.ndarray], np.ndarray]:
    """P(contact at t+1) of a fitted HistGradientBoostingClassifier (a constant where one class is all there is)."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    if y.min() == y.max():
        return lambda z: np.full(len(z), float(y[0]))
    clf = HistGradientBoostingClassifier(random_state=seed).fit(x, y)
    return lambda z: clf.predict_proba(z)[:, 1]


def fit_baselines(dm: ShardDataModule, max_train: int | None = None, seed: int = 0, boxes: int = BOXES,
                  log: Callable[[str], None] = print, mirror: bool = False) -> dict:
    """Fit every baseline on the training split (``mirror``: and its mirror images), score it on the test split;
    the content of baselines.json."""
    from sklearn.exceptions import ConvergenceWarning

    start, layout = time.monotonic(), dm.layout
    if layout.force is None:
        raise ValueError(f"{dm.root} holds no force ({layout.describe()}): the baselines predict the next force")
    full_train, test = read_split(dm, "train"), read_split(dm, "test")
    train = subsample(full_train, max_train, seed)
    if mirror:
        require_symmetric(dm.manifest, dm.root, "--mirror")
        train = with_mirror_images(train, layout)
    unprivileged = no_box_state(layout, full_train, test)  # why there are no privileged baselines, if there are none
    features = Features(dm, train, boxes, q1=None if unprivileged else layout.commanded[0])
    partner = all(k in test for k in PARTNER_ARRAYS)
    log(f"vtp baselines: {len(train['meta'])} {'(with their mirror images) ' if mirror else ''}of "
        f"{len(full_train['meta'])} training samples, {len(test['meta'])} test "
        f"samples of {layout.describe()}, {'with' if partner else 'without'} the contact partner, "
        f"{'with' if DISTANCE in test else 'without'} each sensor's distance to the nearest object "
        f"(read in {time.monotonic() - start:.1f} s)")
    if unprivileged:
        log(f"vtp baselines: no privileged baselines: {unprivileged}")
    x_train, x_test = features.designs(train), features.designs(test)
    x = {kind: (x_train[kind], x_test[kind]) for kind in x_train}
    y_train = features.targets(train)
    label_train = in_contact(train["next_force"]).astype(np.int64)
    mean_force = np.broadcast_to(train["next_force"].mean(0), test["next_force"].shape)

    specs = [
        ("persistence", "persistence (s_t+1 = s_t)", "–", "regressor",
         lambda: score(test, layout, test["proprio"], test["force"])),
        ("mean_force", "mean training force", "–", "regressor", lambda: score(test, layout, None, mean_force)),
    ]
    regressors = [("ridge", "Ridge", "blind"), ("mlp", "MLP (256, 256)", "blind"),
                  ("privileged_mlp", "privileged MLP (256, 256)", "privileged"),
                  ("mlp_velocity", "MLP (256, 256)", "blind+velocity"),
                  ("privileged_mlp_velocity", "privileged MLP (256, 256)", "privileged+velocity")]
    for name, label, kind in (r for r in regressors if r[2] in x):
        def fit(name=name, kind=kind):
            xs, xt = x[kind]
            model = _regressor("ridge" if name == "ridge" else "mlp", seed).fit(xs, y_train)
            return score(test, layout, *features.predictions(test, model.predict(xt)))
        specs.append((name, label, FEATURE_LABELS[kind], "regressor", fit))
    for kind in x:
        def classify(kind=kind):
            proba = _classifier(x[kind][0], label_train, seed)(x[kind][1])
            return score(test, layout, contact_score=proba, contact=proba > 0.5)
        base, _, extra = kind.partition("+")
        specs.append((f"hgb_{base}" + (f"_{extra}" if extra else ""), f"HistGradientBoosting contact ({base})",
                      FEATURE_LABELS[kind], "classifier", classify))

    models = {}
    for i, (name, label, used, kind, run) in enumerate(specs, 1):
        t0 = time.monotonic()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            metrics = run()
        seconds = time.monotonic() - t0
        models[name] = {"label": label, "features": used, "kind": kind, "fit_s": round(seconds, 2), "metrics": metrics}
        summary = (f"force RMSE {metrics['rmse_force']:.4f} N" if "rmse_force" in metrics else
                   f"contact F1 {metrics.get('contact_f1', float('nan')):.3f}")
        log(f"  [{i}/{len(specs)}] {label + ' [' + used + ']':<66} {seconds:6.1f} s   {summary}")
    box_names = [f"box{b}_{f}" for b in range(features.slots) for f in BOX_FEATURES]
    p, a, f = (len(ch) for ch in (layout.proprio, layout.action, layout.force))
    gaps = {} if unprivileged else {"gap": GAP, "gap_velocity": GAP_VELOCITY}
    # how concentrated the force error is: the share of the mean predictor's squared error in its worst 5% of samples
    sse = np.sort(((test["next_force"] - mean_force) ** 2).sum(1))[::-1]
    top5 = float(sse[: max(1, len(sse) // 20)].sum() / max(sse.sum(), 1e-12))
    return {
        "data": str(dm.root), "schema_version": dm.manifest.get("schema_version"), "seed": seed, "boxes": boxes,
        "n_train": len(train["meta"]), "n_train_total": len(full_train["meta"]),
        "train_shards": dm.train_shards, "mirror": mirror, "n_test": len(test["meta"]),
        "contact_threshold_N": CONTACT_THRESHOLD_N, "partner": partner,
        "robot": layout.describe(), "privileged_skipped": unprivileged,
        "features": {"blind": f"standardised proprio [{p}] and action [{a}]",
                     "privileged": [] if unprivileged else
                     ["blind", *box_names, *([f"{DISTANCE}[{f}]"] if DISTANCE in test else [])],
                     "+velocity": f"proprio_t - proprio_t-1 [{p}], scaled by proprio's std"},
        "targets": f"standardised next_proprio - proprio [{p}] and next_force [{f}]",
        **{key: {gap: list(pair) for gap, pair in pairs.items()} for key, pairs in gaps.items()},
        "force_sse_top5_share": top5, "models": models, "seconds": round(time.monotonic() - start, 1),
    }


def markdown(result: dict) -> str:
    partner = has_partner(*(m["metrics"] for m in result["models"].values()))
    lines = [
        f"# Baselines of `{result['data']}`",
        "",
        (f"Fitted on {result['n_train'] // 2} of the {result['n_train_total']} training samples and their mirror "
         "images (`--mirror`)" if result.get("mirror")
         else f"Fitted on {result['n_train']} of the {result['n_train_total']} training samples")
        + (f" (the first {result['train_shards']} shards)" if result.get("train_shards") else "") + ", scored on the "
        f"{result['n_test']} test samples (schema {result['schema_version']}, seed {result['seed']}, "
        f"{result['seconds']} s; {result['robot']}). Contact: some sensor's force above "
        f"{result['contact_threshold_N']} N. Regressors predict the standardised change of proprioception and the "
        f"next force{_privileged_inputs(result)}.",
        "",
        tables(result),
        "",
    ]
    if not partner:
        lines += [f"Per-partner metrics are absent: {no_partner(result)}.", ""]
    if result.get("privileged_skipped"):
        lines += [f"No privileged baselines: {result['privileged_skipped']}.", ""]
    if result.get("force_sse_top5_share") is not None:
        lines += ["The force error is concentrated: 5% of the test samples hold "
                  f"{100 * result['force_sse_top5_share']:.0f}% "
                  "of the mean force's squared error: a few large forces dominate every force RMSE.", ""]
    if "gap" not in result:
        return "\n".join(lines + ["`vtp test` and `vtp fit --test_after_fit true` print a model's row beside these.",
                                  ""])
    lines += ["`vtp test` and `vtp fit --test_after_fit true` print a model's row beside these, and for a vision "
              "model the share of the blind → privileged gap it closes: on force RMSE and object-onset force RMSE "
              f"({' vs '.join(result['gap']['force_rmse'])}) and on contact-onset AUROC "
              f"({' vs '.join(result['gap']['contact_auroc_onset'])}); a model given velocity, between the rows "
              "given it too.", ""]
    return "\n".join(lines)


def _privileged_inputs(result: dict) -> str:
    """What the privileged baselines get beyond the blind ones, as a clause of the page's first paragraph; ""
    where none were fitted (the data record no boxes)."""
    privileged = result["features"]["privileged"]
    if not privileged:
        return ""
    measured = any("object_distance" in f for f in privileged)
    distance = " and each sensor's distance to the nearest box" if measured else ""
    return (f"; the privileged ones also get the state at t of the {result['boxes']} box(es) "
            f"nearest the arm's azimuth{distance}")


def json_safe(value):
    """``value`` with every non-finite float as None, which JSON has (NaN and infinity it has not)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [json_safe(v) for v in value]
    return value
