"""`vtp baselines`: what a model must beat, fitted on the training split and scored on the test split.

    vtp baselines --data data/small [--out DIR] [--max_train N] [--train_shards N] [--mirror] [--seed 0]

Regressors of (proprio, action) -> (next_proprio, next_force), standardised with the dataset's own
statistics (dataset.json, vtp.data.normalization) and, like the model, predicting proprioception as a
change: persistence (s_t+1 = s_t), the training split's mean force, Ridge and an MLP (256, 256). A
*privileged* MLP also gets the boxes' true state at t (meta.json: size, mass and pose of the ``--boxes``
boxes nearest the arm's azimuth, in the arm's cylindrical frame) and, in schema-2 data, each link's
distance to the nearest box (object_distance.npy): the upper reference for what a camera could add.
Contact at t+1 has classifiers of the same blind and privileged features (HistGradientBoosting).

One box by default: on data/small (40 training episodes) the state of every box let the MLP tell the
episodes apart and memorise them (force RMSE 0.39 N against the blind 0.30 N; the nearest box and the
distances: 0.29 N). Early stopping holds out random samples of the same episodes, so it does not see this.

Every number comes from the model's own metric code (vtp.model.contact_metrics) in physical units.
Writes baselines.json and baselines.md into the data folder (or --out); `vtp test` and `vtp report`
print them beside a model.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from vtp.data.datamodule import ShardDataModule
from vtp.data.mirror import mirror_arrays, mirror_pose, require_symmetric
from vtp.data.shard_reader import NpyDecoder, read_samples
from vtp.data.stats import CONTACT_THRESHOLD_N
from vtp.data.velocity import velocity
from vtp.evaluation.against_baselines import BASELINES_FILE, NO_PARTNER, has_partner, tables
from vtp.model.contact_metrics import contact_metrics, in_contact

ARRAYS = ("proprio", "action", "next_proprio", "force", "next_force")
PARTNER_ARRAYS = ("object_force", "next_object_force")
DISTANCE = "object_distance"
Q1 = 20  # index of q1 (rotary, about the vertical axis) in proprio
# per box: its azimuth relative to the arm's (q1), radius and height of its centre, its yaw relative to
# its azimuth (a box looks the same every quarter turn: sin and cos of 4 x), half extents and mass
BOX_FEATURES = ("present", "sin_dangle", "cos_dangle", "radius", "z", "sin_4yaw", "cos_4yaw",
                "half_x", "half_y", "half_z", "mass")
BOXES = 1  # boxes given to the privileged baselines, nearest the arm's azimuth first
# which rows the gap share compares (see vtp.evaluation.against_baselines); the velocity pair for models given velocity
GAP = {"force_rmse": ("mlp", "privileged_mlp"), "force_rmse_object_onset": ("mlp", "privileged_mlp"),
       "contact_auroc_onset": ("hgb_blind", "hgb_privileged")}
GAP_VELOCITY = {"force_rmse": ("mlp_velocity", "privileged_mlp_velocity"),
                "force_rmse_object_onset": ("mlp_velocity", "privileged_mlp_velocity"),
                "contact_auroc_onset": ("hgb_blind_velocity", "hgb_privileged_velocity")}
# feature set -> (what it holds, as the tables show it); "+velocity" sets add proprio_t - proprio_t-1
FEATURE_LABELS = {"blind": "proprio, action", "privileged": "proprio, action, box state",
                  "blind+velocity": "proprio, velocity, action", "privileged+velocity": "proprio, velocity, action, box state"}


# ----------------------------------------------------------------------------------------- data


def read_split(dm: ShardDataModule, split: str) -> dict:
    """Every sample of ``split`` in stored order: arrays in physical units, plus each sample's meta.json."""
    held = set(dm.manifest.get("keys", {}))
    names = [*ARRAYS, *(k for k in (*PARTNER_ARRAYS, DISTANCE) if f"{k}.npy" in held)]
    npy, columns, metas = NpyDecoder(), {k: [] for k in names}, []
    for shard, size in zip(dm.shards(split), dm.shard_sizes(split)):
        for raw in read_samples(shard, size):  # the count dataset.json records, as the loader checks it
            for k in names:
                columns[k].append(np.array(npy(raw[f"{k}.npy"]), dtype=np.float32))
            metas.append(json.loads(bytes(raw["meta.json"])))
    if not metas:
        raise ValueError(f"{dm.root}: the {split} split holds no samples")
    out = {k: np.stack(v) for k, v in columns.items()}
    out["velocity"] = velocity(out["proprio"], [m["episode"] for m in metas], [m["step"] for m in metas])
    out["meta"] = metas
    return out


def subsample(data: dict, n: int | None, seed: int) -> dict:
    total = len(data["meta"])
    if n is None or n >= total:
        return data
    keep = np.sort(np.random.default_rng(seed).choice(total, size=n, replace=False))
    return {k: ([v[i] for i in keep] if k == "meta" else v[keep]) for k, v in data.items()}


def with_mirror_images(data: dict) -> dict:
    """The split and, after it, each sample's mirror image across the scene's plane of symmetry (vtp.data.mirror):
    the augmentation `vtp fit` has as ``mirror``, given to the baselines."""
    arrays = {k: v for k, v in data.items() if k != "meta"}
    mirrored = mirror_arrays(arrays)
    metas = [{**m, "box_poses": [dict(zip(("position", "orientation"), mirror_pose(p["position"], p["orientation"])))
                                 for p in m["box_poses"]]} for m in data["meta"]]
    return {**{k: np.concatenate([arrays[k], mirrored[k]]) for k in arrays}, "meta": data["meta"] + metas}


def box_features(metas: list[dict], q1: np.ndarray, slots: int) -> np.ndarray:
    """[N, slots * len(BOX_FEATURES)]: the boxes at t in the arm's cylindrical frame, the ``slots`` nearest the
    arm's azimuth first, zero-padded where a scene has fewer."""
    out = np.zeros((len(metas), slots, len(BOX_FEATURES)), dtype=np.float32)
    for i, meta in enumerate(metas):
        rows = []
        for box, pose in zip(meta["boxes"], meta["box_poses"]):
            x, y, z = pose["position"]
            qx, qy, qz, qw = pose["orientation"]
            azimuth = math.atan2(y, x)
            dangle = math.remainder(azimuth - float(q1[i]), math.tau)
            yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)) - azimuth
            rows.append((abs(dangle), [1.0, math.sin(dangle), math.cos(dangle), math.hypot(x, y), z,
                                       math.sin(4 * yaw), math.cos(4 * yaw), *box["half_extents"], box["mass"]]))
        rows.sort(key=lambda r: r[0])
        for j, (_, row) in enumerate(rows[:slots]):
            out[i, j] = row
    return out.reshape(len(metas), -1)


class Features:
    """Blind (standardised proprio and action) and privileged (those plus the boxes' state) design matrices."""

    def __init__(self, dm: ShardDataModule, train: dict, boxes: int = BOXES):
        self.norm = dm.normalization
        self.slots = boxes
        extra = self._extra(train)
        std = extra.std(0)
        self.extra_mean, self.extra_std = extra.mean(0), np.where(std > 1e-6, std, 1.0)  # constant: left unscaled

    def standardize(self, modality: str, x: np.ndarray) -> np.ndarray:
        return self.norm.normalize(modality, torch.from_numpy(x)).numpy()

    def denormalize(self, modality: str, x: np.ndarray) -> np.ndarray:
        return self.norm.denormalize(modality, torch.from_numpy(x.astype(np.float32))).numpy()

    def _extra(self, data: dict) -> np.ndarray:
        parts = [box_features(data["meta"], data["proprio"][:, Q1], self.slots)]
        if DISTANCE in data:
            parts.append(data[DISTANCE])
        return np.concatenate(parts, axis=1)

    def blind(self, data: dict) -> np.ndarray:
        return np.concatenate([self.standardize("proprio", data["proprio"]), self.standardize("action", data["action"])], 1)

    def privileged(self, data: dict) -> np.ndarray:
        return np.concatenate([self.blind(data), (self._extra(data) - self.extra_mean) / self.extra_std], 1)

    def designs(self, data: dict) -> dict[str, np.ndarray]:
        """The design matrix of each FEATURE_LABELS set; the box features computed once."""
        base = {"blind": self.blind(data), "privileged": self.privileged(data)}
        velocity = self.standardize("velocity", data["velocity"])
        return {kind: np.concatenate([base[kind.partition("+")[0]], velocity], 1) if "+" in kind else base[kind]
                for kind in FEATURE_LABELS}

    def targets(self, data: dict) -> np.ndarray:
        """Standardised change of proprio and standardised next force."""
        change = self.standardize("proprio", data["next_proprio"]) - self.standardize("proprio", data["proprio"])
        return np.concatenate([change, self.standardize("force", data["next_force"])], 1)

    def predictions(self, data: dict, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(next_proprio, next_force) in physical units from standardised regressor outputs."""
        n = data["proprio"].shape[1]
        proprio = self.denormalize("proprio", self.standardize("proprio", data["proprio"]) + y[:, :n])
        return proprio, self.denormalize("force", y[:, n:])


# ----------------------------------------------------------------------------------------- scoring


def score(test: dict, next_proprio: np.ndarray | None = None, next_force: np.ndarray | None = None,
          contact_score: np.ndarray | None = None, contact: np.ndarray | None = None) -> dict[str, float]:
    """The model's metrics of one baseline's test predictions (physical units)."""
    metrics = {}
    if next_proprio is not None:
        metrics["rmse_proprio"] = float(np.sqrt(np.mean((next_proprio.astype(np.float64) - test["next_proprio"]) ** 2)))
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
    # alpha: L2 in standardised units; 1.0 did a little better than sklearn's 1e-4 on data/small, blind or not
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

    start = time.monotonic()
    full_train, test = read_split(dm, "train"), read_split(dm, "test")
    train = subsample(full_train, max_train, seed)
    if mirror:
        require_symmetric(dm.manifest, dm.root, "--mirror")
        train = with_mirror_images(train)
    features = Features(dm, train, boxes)
    partner = all(k in test for k in PARTNER_ARRAYS)
    log(f"vtp baselines: {len(train['meta'])} {'(with their mirror images) ' if mirror else ''}of "
        f"{len(full_train['meta'])} training samples, {len(test['meta'])} test "
        f"samples, {'with' if partner else 'without'} the contact partner, distance to the boxes "
        f"{'given' if DISTANCE in test else 'absent'} (read in {time.monotonic() - start:.1f} s)")
    x_train, x_test = features.designs(train), features.designs(test)
    x = {kind: (x_train[kind], x_test[kind]) for kind in FEATURE_LABELS}
    y_train = features.targets(train)
    label_train = in_contact(train["next_force"]).astype(np.int64)
    mean_force = np.broadcast_to(train["next_force"].mean(0), test["next_force"].shape)

    specs = [
        ("persistence", "persistence (s_t+1 = s_t)", "–", "regressor",
         lambda: score(test, test["proprio"], test["force"])),
        ("mean_force", "mean training force", "–", "regressor", lambda: score(test, None, mean_force)),
    ]
    regressors = [("ridge", "Ridge", "blind"), ("mlp", "MLP (256, 256)", "blind"),
                  ("privileged_mlp", "privileged MLP (256, 256)", "privileged"),
                  ("mlp_velocity", "MLP (256, 256)", "blind+velocity"),
                  ("privileged_mlp_velocity", "privileged MLP (256, 256)", "privileged+velocity")]
    for name, label, kind in regressors:
        def fit(name=name, kind=kind):
            xs, xt = x[kind]
            model = _regressor("ridge" if name == "ridge" else "mlp", seed).fit(xs, y_train)
            return score(test, *features.predictions(test, model.predict(xt)))
        specs.append((name, label, FEATURE_LABELS[kind], "regressor", fit))
    for kind in FEATURE_LABELS:
        def classify(kind=kind):
            proba = _classifier(x[kind][0], label_train, seed)(x[kind][1])
            return score(test, contact_score=proba, contact=proba > 0.5)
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
    # how concentrated the force error is: the share of the mean predictor's squared error in its worst 5% of samples
    sse = np.sort(((test["next_force"] - mean_force) ** 2).sum(1))[::-1]
    top5 = float(sse[: max(1, len(sse) // 20)].sum() / max(sse.sum(), 1e-12))
    return {
        "data": str(dm.root), "schema_version": dm.manifest.get("schema_version"), "seed": seed, "boxes": boxes,
        "n_train": len(train["meta"]), "n_train_total": len(full_train["meta"]),
        "train_shards": dm.train_shards, "mirror": mirror, "n_test": len(test["meta"]),
        "contact_threshold_N": CONTACT_THRESHOLD_N, "partner": partner,
        "features": {"blind": "standardised proprio [23] and action [3]",
                     "privileged": ["blind", *box_names, *([f"{DISTANCE}[20]"] if DISTANCE in test else [])],
                     "+velocity": "proprio_t - proprio_t-1 [23], scaled by proprio's std"},
        "targets": "standardised next_proprio - proprio [23] and next_force [20]",
        "gap": {gap: list(pair) for gap, pair in GAP.items()},
        "gap_velocity": {gap: list(pair) for gap, pair in GAP_VELOCITY.items()},
        "force_sse_top5_share": top5, "models": models, "seconds": round(time.monotonic() - start, 1),
    }


def markdown(result: dict) -> str:
    partner = has_partner(*(m["metrics"] for m in result["models"].values()))
    lines = [
        f"# Baselines of `{result['data']}`",
        "",
        (f"Fitted on {result['n_train'] // 2} of the {result['n_train_total']} training samples and their mirror images "
         "(`--mirror`)" if result.get("mirror") else f"Fitted on {result['n_train']} of the {result['n_train_total']} "
         "training samples")
        + (f" (the first {result['train_shards']} shards)" if result.get("train_shards") else "") + ", scored on the "
        f"{result['n_test']} test samples (schema {result['schema_version']}, seed {result['seed']}, "
        f"{result['seconds']} s). Contact: some link's force above {result['contact_threshold_N']} N. "
        "Regressors predict the standardised change of proprioception and the next force; the privileged "
        f"ones also get the state at t of the {result['boxes']} box(es) nearest the arm's azimuth" + (" and each link's distance to the nearest box" if any(
            "object_distance" in f for f in result["features"]["privileged"]) else "") + ".",
        "",
        tables(result),
        "",
    ]
    if not partner:
        lines += [f"Per-partner metrics are absent: {NO_PARTNER}.", ""]
    if result.get("force_sse_top5_share") is not None:
        lines += [f"The force error is concentrated: 5% of the test samples hold {100 * result['force_sse_top5_share']:.0f}% "
                  "of the mean force's squared error: a few large forces dominate every force RMSE.", ""]
    lines += ["`vtp test` and `vtp fit --test_after_fit true` print a model's row beside these, and for a vision "
              "model the share of the blind → privileged gap it closes: on force RMSE and object-onset force RMSE "
              f"({' vs '.join(result['gap']['force_rmse'])}) and on contact-onset AUROC "
              f"({' vs '.join(result['gap']['contact_auroc_onset'])}); a model given velocity, between the rows "
              "given it too.", ""]
    return "\n".join(lines)


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vtp baselines", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a `vtp data` output folder (holds dataset.json)")
    p.add_argument("--out", help="where baselines.json and baselines.md go (default: the data folder)")
    p.add_argument("--max_train", type=int, help="fit on at most this many training samples (random, seeded)")
    p.add_argument("--train_shards", type=int,
                   help="fit on the first N training shards only (whole episodes, as `vtp fit`'s data.train_shards)")
    p.add_argument("--mirror", action="store_true",
                   help="fit on the training samples and their mirror images (vtp.data.mirror), as `vtp fit`'s model.mirror")
    p.add_argument("--seed", type=int, default=0, help="seed of the subsample and of the MLPs and classifiers")
    p.add_argument("--boxes", type=int, default=BOXES,
                   help="boxes whose state the privileged baselines get, nearest the arm's azimuth first")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if (args.max_train is not None and args.max_train < 2) or args.boxes < 0:
        print("vtp baselines: --max_train must be >= 2 and --boxes >= 0", file=sys.stderr)
        return 2
    try:
        dm = ShardDataModule(args.data, num_workers=0, train_shards=args.train_shards)
        result = _json_safe(fit_baselines(dm, args.max_train, args.seed, args.boxes, log=lambda s: print(s, flush=True),
                                           mirror=args.mirror))
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"vtp baselines: {err}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(args.data)
    out.mkdir(parents=True, exist_ok=True)
    (out / BASELINES_FILE).write_text(json.dumps(result, indent=1))
    (out / "baselines.md").write_text(markdown(result))
    print(f"vtp baselines: {result['seconds']} s -> {out / BASELINES_FILE}, {out / 'baselines.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
