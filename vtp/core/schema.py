"""The sample schema: the contract between `vtp data`, the data module and every user.

One webdataset sample is one transition (s_t, a_t, s_t+1), keyed ``ep{episode:06d}t{step:04d}``.
Units: rad for revolute joints, m for prismatic joints, N for forces, m for distances, pixels for flow.

Schema 2 adds the contact partner: ``object_force``/``next_object_force`` are the part of
``force``/``next_force`` that the movable boxes exert (same per-link mean over the 100 physics steps before
t; the ground's part is ``force - object_force``), and ``object_distance`` is each link's distance to the
nearest box at t, clipped to [0, OBJECT_DISTANCE_CLIP]. A schema-1 dataset lacks these three keys; no vtp
writes one today, and the readers refuse it in one line (`refused_schema`): regenerate it with `vtp data`.
"""

from __future__ import annotations

SCHEMA_VERSION = 2
# versions the readers accept
READABLE_SCHEMA_VERSIONS = (2,)
# keys added by each schema version (absent from datasets of older versions)
ADDED_IN_VERSION = {2: ("object_force.npy", "next_object_force.npy", "object_distance.npy")}

# a link (or a sample, by its total) is in contact where its normal force is above this (N): the contact labels,
# the metrics' regimes and the contact heads' targets all use it
CONTACT_THRESHOLD_N = 0.01
# object_distance.npy: a link farther than this from every box (or with no box in the scene) reads this (m)
OBJECT_DISTANCE_CLIP = 0.1

KEY_FORMAT = "ep{episode:06d}t{step:04d}"  # what dataset.json records as key_format


def refused_schema(version, where: str) -> str | None:
    """Why a dataset of schema ``version`` cannot be read, as one line naming ``where`` (its dataset.json) and
    what to run; None for a version the readers accept."""
    if version in READABLE_SCHEMA_VERSIONS:
        return None
    if isinstance(version, int) and version < SCHEMA_VERSION:
        return (f"{where}: schema version {version}, written by a vtp before the contact partner was recorded "
                f"({', '.join(ADDED_IN_VERSION[SCHEMA_VERSION])}); this vtp reads schema "
                f"{', '.join(map(str, READABLE_SCHEMA_VERSIONS))}: regenerate the data with `vtp data`")
    return (f"{where}: schema version {version!r}, which this vtp does not know (it reads schema "
            f"{', '.join(map(str, READABLE_SCHEMA_VERSIONS))}): a newer vtp wrote it, or the file is damaged")


def sample_key(episode: int, step: int) -> str:
    """The key of a sample in the shards (KEY_FORMAT); ``parse_sample_key`` reads it back."""
    return KEY_FORMAT.format(episode=episode, step=step)


def parse_sample_key(key: str) -> tuple[int, int]:
    """(episode, step) of a key made by ``sample_key``; ValueError for any other string."""
    episode, sep, step = key[2:].partition("t")
    if not (key.startswith("ep") and sep and episode.isdigit() and step.isdigit()):
        raise ValueError(f"{key!r} is not a sample key {KEY_FORMAT}")
    return int(episode), int(step)


def split_shard_name(split: str, index: int) -> str:
    return f"{split}-{index:06d}.tar"


SPLITS = ("train", "val", "test")
