"""`vtp data upgrade`: record in a dataset of an older vtp what every dataset of this one records.

A vtp before 0.1.0's layouts (2026-12-21) wrote no ``modalities`` (the robot's layout) in dataset.json, and one
before 2026-12-15 no sha256 of its shards; this vtp's readers refuse such a dataset in one line
(vtp.data.integrity.read_manifest). Those vtps wrote our simulator's samples only, so the layout is the simulated
finger's of the link count and image size its ``keys`` show (vtp.sim.layout.finger_layout), with the contact
partner (schema 2; a schema-1 dataset lacks the partner's files, which no upgrade can add: it is refused, to be
regenerated). The shards are counted and hashed as they are; only dataset.json is
rewritten, so an upgrade costs one read of the shards.
"""

from __future__ import annotations

import json
from pathlib import Path

from vtp.core.schema import refused_schema
from vtp.data.dataset_layout import MODALITIES_KEY
from vtp.data.integrity import MANIFEST, ManifestError, read_manifest, sha256_file, too_old
from vtp.data.shard_reader import count_samples
from vtp.data.shards import write_atomic
from vtp.sim.layout import finger_layout


def upgrade(root: str | Path) -> list[str]:
    """Record an older dataset's layout and shard hashes in its dataset.json.

    Args:
        root: the dataset folder.

    Returns:
        What was recorded, one phrase each; [] for a dataset this vtp reads as it is.

    Raises:
        FileNotFoundError: no folder, no dataset.json or a shard it lists missing.
        ManifestError: a dataset.json that is not JSON, whose keys show no simulator's samples, or a shard whose
            sample count is not the one dataset.json records (damaged: regenerate it), one line each.
    """
    root = Path(root)
    path = root / MANIFEST
    if not path.is_file():
        read_manifest(root)  # the one-line error for a missing folder or file
    try:
        manifest = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ManifestError(f"{path} is damaged, not JSON ({err}); regenerate it with `vtp data`") from None
    if isinstance(manifest, dict) and (refusal := refused_schema(manifest.get("schema_version"), str(path))):
        raise ManifestError(refusal)  # schema 1: the contact partner's files, which no upgrade can add
    if not isinstance(manifest, dict) or not too_old(manifest):
        read_manifest(root)  # damaged, or a dataset of this vtp's: nothing to record
        return []
    done = []
    if MODALITIES_KEY not in manifest:
        manifest = _with_layout(manifest, str(path))
        done.append(f"the layout ({manifest[MODALITIES_KEY]['robot']})")
    if any("shard_sha256" not in entry for entry in manifest.get("splits", {}).values()):
        _hash_shards(root, manifest)
        done.append("each shard's sha256")
    write_atomic(path, json.dumps(manifest, indent=1))
    read_manifest(root)  # what the readers will check
    return done


def _with_layout(manifest: dict, where: str) -> dict:
    """``manifest`` with the layout its keys imply under ``modalities``, before ``keys`` as the writer puts it."""
    keys = manifest.get("keys") or {}
    try:
        links, size = int(keys["force.npy"]["shape"][0]), int(keys["rgb.npy"]["shape"][0])
    except (KeyError, TypeError, IndexError, ValueError):
        raise ManifestError(f"{where}: records neither {MODALITIES_KEY!r} nor the simulator's keys (force.npy, "
                            "rgb.npy): not a dataset of vtp's; regenerate it with `vtp data`") from None
    layout = finger_layout(links, size)
    out = {}
    for key, value in manifest.items():
        if key == "keys":
            out[MODALITIES_KEY] = layout.to_json()
        out[key] = value
    out.setdefault(MODALITIES_KEY, layout.to_json())
    return out


def _hash_shards(root: Path, manifest: dict) -> None:
    """Record each shard's sha256 in ``manifest``'s splits, in place, once its sample count is the recorded one."""
    for split, entry in manifest["splits"].items():
        hashes = []
        for name, samples in zip(entry["shards"], entry["shard_sizes"]):
            shard = root / name
            if not shard.is_file():
                raise FileNotFoundError(f"{root}: {split} shard {name} missing; regenerate the dataset with `vtp data`")
            if (found := count_samples(shard)) != samples:
                raise ManifestError(f"shard {shard} holds {found} samples, dataset.json records {samples} (damaged); "
                                    "regenerate the dataset with `vtp data`")
            hashes.append(sha256_file(shard))
        entry["shard_sha256"] = hashes
