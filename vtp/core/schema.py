"""The sample schema: the contract between `vtp data`, the data module and every user.

One webdataset sample is one transition (s_t, a_t, s_t+1), keyed ``ep{episode:06d}t{step:04d}``.
Units: rad for revolute joints, m for prismatic joints, N for forces, m for distances, pixels for flow.

Schema 2 adds the contact partner: ``object_force``/``next_object_force`` are the part of
``force``/``next_force`` that the movable boxes exert (same per-link mean over the 100 physics steps before
t; the ground's part is ``force - object_force``), and ``object_distance`` is each link's distance to the
nearest box at t, clipped to [0, OBJECT_DISTANCE_CLIP]. A schema-1 dataset lacks these three keys.
"""

from __future__ import annotations

import numpy as np

SCHEMA_VERSION = 2
# versions the readers accept: a dataset written by an older vtp keeps working without the keys it lacks
READABLE_SCHEMA_VERSIONS = (1, 2)
# keys added by each schema version (absent from datasets of older versions)
ADDED_IN_VERSION = {2: ("object_force.npy", "next_object_force.npy", "object_distance.npy")}

N_FINGER_JOINTS = 20
N_ARM_JOINTS = 3
PROPRIO_DIM = N_FINGER_JOINTS + N_ARM_JOINTS
FORCE_DIM = N_FINGER_JOINTS
ACTION_DIM = N_ARM_JOINTS
ARM_JOINTS = slice(N_FINGER_JOINTS, PROPRIO_DIM)  # q1, q2, q3 within proprio
Q1_INDEX = N_FINGER_JOINTS  # q1 (rotary, about the vertical axis) within proprio
IMAGE_SIZE = 64
# a link (or a sample, by its total) is in contact where its normal force is above this (N): the contact labels,
# the metrics' regimes and the contact heads' targets all use it
CONTACT_THRESHOLD_N = 0.01
# object_distance.npy: a link farther than this from every box (or with no box in the scene) reads this (m)
OBJECT_DISTANCE_CLIP = 0.1

# file key in the shard -> (dtype, shape)
SAMPLE_KEYS: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
    "proprio.npy": (np.dtype(np.float32), (PROPRIO_DIM,)),
    "force.npy": (np.dtype(np.float32), (FORCE_DIM,)),
    "rgb.npy": (np.dtype(np.uint8), (IMAGE_SIZE, IMAGE_SIZE, 3)),
    "action.npy": (np.dtype(np.float32), (ACTION_DIM,)),
    "next_proprio.npy": (np.dtype(np.float32), (PROPRIO_DIM,)),
    "next_force.npy": (np.dtype(np.float32), (FORCE_DIM,)),
    "next_rgb.npy": (np.dtype(np.uint8), (IMAGE_SIZE, IMAGE_SIZE, 3)),
    "flow.npy": (np.dtype(np.float16), (IMAGE_SIZE, IMAGE_SIZE, 2)),
    # schema 2: the contact partner (N from the boxes, per link) and the distance to the boxes (m, per link)
    "object_force.npy": (np.dtype(np.float32), (FORCE_DIM,)),
    "next_object_force.npy": (np.dtype(np.float32), (FORCE_DIM,)),
    "object_distance.npy": (np.dtype(np.float32), (FORCE_DIM,)),
}

PROPRIO_NAMES = [f"finger_q{i:02d}" for i in range(N_FINGER_JOINTS)] + ["q1", "q2", "q3"]
PROPRIO_UNITS = ["rad"] * N_FINGER_JOINTS + ["rad", "m", "m"]
FORCE_NAMES = [f"link{i:02d}" for i in range(N_FINGER_JOINTS)]
ACTION_NAMES = ["dq1", "dq2", "dq3"]
ACTION_UNITS = ["rad", "m", "m"]



KEY_FORMAT = "ep{episode:06d}t{step:04d}"  # what dataset.json records as key_format


def sample_key(episode: int, step: int) -> str:
    """The key of a sample in the shards (KEY_FORMAT); :func:`parse_sample_key` reads it back."""
    return KEY_FORMAT.format(episode=episode, step=step)


def parse_sample_key(key: str) -> tuple[int, int]:
    """(episode, step) of a key made by :func:`sample_key`; ValueError for any other string."""
    episode, sep, step = key[2:].partition("t")
    if not (key.startswith("ep") and sep and episode.isdigit() and step.isdigit()):
        raise ValueError(f"{key!r} is not a sample key {KEY_FORMAT}")
    return int(episode), int(step)


def split_shard_name(split: str, index: int) -> str:
    return f"{split}-{index:06d}.tar"


SPLITS = ("train", "val", "test")
