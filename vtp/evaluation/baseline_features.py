"""What the baselines see: a split's arrays in physical units, its mirror images, and the feature sets
(blind: proprioception and action; privileged: also the box state; each optionally with velocity).

The sizes are the dataset's (its layout, vtp.data.dataset_layout). The box state is our simulator's (meta.json's
boxes and box poses, the arm's azimuth q1): data without it get no privileged features (``no_box_state``)."""

from __future__ import annotations

import json
import math

import numpy as np
import torch

from vtp.core.layout import Layout
from vtp.data.datamodule import ShardDataModule
from vtp.data.mirror import mirror_arrays, mirror_pose
from vtp.data.shard_reader import NpyDecoder, read_samples
from vtp.data.velocity import velocity

# feature set -> (what it holds, as the tables show it); "+velocity" sets add proprio_t - proprio_t-1
FEATURE_LABELS = {"blind": "proprio, action", "privileged": "proprio, action, box state",
                  "blind+velocity": "proprio, velocity, action",
                  "privileged+velocity": "proprio, velocity, action, box state"}

ARRAYS = ("proprio", "action", "next_proprio", "force", "next_force")


PARTNER_ARRAYS = ("object_force", "next_object_force")


DISTANCE = "object_distance"


# per box: its azimuth relative to the arm's (q1), radius and height of its centre, its yaw relative to
# its azimuth (a box looks the same every quarter turn: sin and cos of 4 x), half extents and mass
BOX_FEATURES = ("present", "sin_dangle", "cos_dangle", "radius", "z", "sin_4yaw", "cos_4yaw",
                "half_x", "half_y", "half_z", "mass")


BOXES = 1  # boxes given to the privileged baselines, nearest the arm's azimuth first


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


def no_box_state(layout: Layout, *splits: dict) -> str | None:
    """Why ``splits`` (read_split's) give the privileged baselines no box state, or None where they do: the box
    state is our simulator's, every sample's meta.json listing the boxes and their poses, measured about the
    arm's azimuth (the first joint the action commands, q1). What the data lack is said first: a scene without
    boxes, then an action that commands no joint."""
    for data in splits:
        if any("boxes" not in m or "box_poses" not in m for m in data["meta"]):
            return ("the samples' meta.json lists no boxes (boxes, box_poses: the scene's true state, which our "
                    "simulator records)")
    if not layout.commanded:
        return (f"the action of {layout.robot or 'this robot'} commands no proprio channel, about whose azimuth "
                "the boxes' state is measured (the layout's commanded)")
    return None


def subsample(data: dict, n: int | None, seed: int) -> dict:
    total = len(data["meta"])
    if n is None or n >= total:
        return data
    keep = np.sort(np.random.default_rng(seed).choice(total, size=n, replace=False))
    return {k: ([v[i] for i in keep] if k == "meta" else v[keep]) for k, v in data.items()}


def with_mirror_images(data: dict, layout: Layout) -> dict:
    """The split and, after it, each sample's mirror image across the scene's plane of symmetry (vtp.data.mirror):
    the augmentation `vtp fit` has as ``mirror``, given to the baselines."""
    arrays = {k: v for k, v in data.items() if k != "meta"}
    mirrored = mirror_arrays(arrays, layout)
    metas = [{**m, "box_poses": [dict(zip(("position", "orientation"), mirror_pose(p["position"], p["orientation"])))
                                 for p in m["box_poses"]]} if "box_poses" in m else m for m in data["meta"]]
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
    """Blind (standardised proprio and action) and privileged (those plus the boxes' state) design matrices.

    ``q1``: the proprio channel of the arm's azimuth, which the box state is measured about; None: no box state
    (``no_box_state``), and so no privileged designs."""

    def __init__(self, dm: ShardDataModule, train: dict, boxes: int = BOXES, q1: int | None = None):
        self.norm = dm.statistics
        self.slots, self.q1 = boxes, q1
        if q1 is not None:
            extra = self._extra(train)
            std = extra.std(0)
            self.extra_mean, self.extra_std = extra.mean(0), np.where(std > 1e-6, std, 1.0)  # constant: unscaled

    def standardize(self, modality: str, x: np.ndarray) -> np.ndarray:
        return self.norm.standardize(modality, torch.from_numpy(x)).numpy()

    def destandardize(self, modality: str, x: np.ndarray) -> np.ndarray:
        return self.norm.destandardize(modality, torch.from_numpy(x.astype(np.float32))).numpy()

    def _extra(self, data: dict) -> np.ndarray:
        parts = [box_features(data["meta"], data["proprio"][:, self.q1], self.slots)]
        if DISTANCE in data:
            parts.append(data[DISTANCE])
        return np.concatenate(parts, axis=1)

    def blind(self, data: dict) -> np.ndarray:
        return np.concatenate([self.standardize("proprio", data["proprio"]),
                               self.standardize("action", data["action"])], 1)

    def privileged(self, data: dict) -> np.ndarray:
        return np.concatenate([self.blind(data), (self._extra(data) - self.extra_mean) / self.extra_std], 1)

    def designs(self, data: dict) -> dict[str, np.ndarray]:
        """The design matrix of each FEATURE_LABELS set (the privileged ones where there is a box state); the box
        features computed once."""
        base = {"blind": self.blind(data)} | ({"privileged": self.privileged(data)} if self.q1 is not None else {})
        velocity = self.standardize("velocity", data["velocity"])
        return {kind: np.concatenate([base[kind.partition("+")[0]], velocity], 1) if "+" in kind else base[kind]
                for kind in FEATURE_LABELS if kind.partition("+")[0] in base}

    def targets(self, data: dict) -> np.ndarray:
        """Standardised change of proprio and standardised next force."""
        change = self.standardize("proprio", data["next_proprio"]) - self.standardize("proprio", data["proprio"])
        return np.concatenate([change, self.standardize("force", data["next_force"])], 1)

    def predictions(self, data: dict, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(next_proprio, next_force) in physical units from standardised regressor outputs."""
        n = data["proprio"].shape[1]
        proprio = self.destandardize("proprio", self.standardize("proprio", data["proprio"]) + y[:, :n])
        return proprio, self.destandardize("force", y[:, n:])
