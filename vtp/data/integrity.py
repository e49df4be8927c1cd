"""What `vtp data` left on disk, checked: dataset.json readable, shards whole and as written, values sane.

Each shard's sha256 and sample count are recorded when it is written (``.parts/{shard}.json``, then
``dataset.json``). ``vtp data`` checks its finished shards against them when it resumes and replaces a
damaged one; ``vtp data verify`` checks a whole folder; the loader checks each shard's sample count
(cheap: the tar headers) and each sample's float arrays (finite, within ``VALUE_LIMIT``), but hashes
nothing in its hot path.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from vtp.core.filenames import DATASET_MANIFEST
from vtp.core.schema import SPLITS
from vtp.data.dataset_layout import MODALITIES_KEY
from vtp.data.shard_reader import ShardFormatError, count_samples

MANIFEST = DATASET_MANIFEST
RECORDING = "recording.json"  # what `vtp control --record` writes beside its shards (vtp.control.record)
VALUE_LIMIT = 1e6  # no float of the schema (rad, m, N, px) comes near it: beyond, the simulator blew up


class ManifestError(ValueError):
    """dataset.json is not JSON, or lacks what the readers need."""


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def shard_problem(path: Path, samples: int, sha256: str | None) -> str | None:
    """What is wrong with the shard at ``path`` (expected to hold ``samples`` samples and, unless None,
    to hash to ``sha256``); None if nothing is."""
    if not path.is_file():
        return "missing"
    try:
        found = count_samples(path)
    except (OSError, ShardFormatError) as err:
        return f"unreadable ({err})"
    if found != samples:
        return f"holds {found} samples, {samples} expected (truncated or rewritten)"
    if sha256 is not None and sha256_file(path) != sha256:
        return "sha256 differs from the one recorded when it was written (damaged)"
    return None


def value_problem(array: np.ndarray) -> str | None:
    """None if every value of a float array is finite and within ±VALUE_LIMIT; else what is wrong.

    Cheap enough for the loader's decode (microseconds per array: docs/results/benchmarks):
    one dot product (float32/64: a NaN, an infinity or a large value makes it NaN, inf or large) or one
    pass over the bits (float16, whose largest finite value, 65504, is within the limit); the exact
    check runs only when that one trips.
    """
    if not array.size:
        return None
    if array.dtype == np.float16:
        exponents = np.ascontiguousarray(array).reshape(-1).view(np.uint16) & 0x7FFF
        if int(exponents.max()) < 0x7C00:  # all exponent bits set: an infinity or a NaN
            return None
    elif array.dtype in (np.float32, np.float64):
        flat = array.reshape(-1)
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow here is what is looked for
            norm2 = float(np.dot(flat, flat))
        if norm2 <= VALUE_LIMIT**2:
            return None
    finite = np.isfinite(array)
    if not finite.all():
        bad = array[~finite]
        return f"holds a non-finite value ({bad.flat[0]}, {bad.size} of {array.size})"
    hi, lo = float(array.max()), float(array.min())
    if hi <= VALUE_LIMIT and lo >= -VALUE_LIMIT:
        return None
    value = hi if abs(hi) >= abs(lo) else lo
    return f"holds {value:g}, beyond ±{VALUE_LIMIT:g} (a simulator blow-up?)"


def read_manifest(root: str | Path) -> dict:
    """The dataset.json of a `vtp data` folder, with the structure the readers rely on checked.

    Raises FileNotFoundError (no folder, no dataset.json) or ManifestError, each one line naming the file.
    """
    root = Path(root)
    path = root / MANIFEST
    if not root.is_dir():
        raise FileNotFoundError(f"data folder {root} does not exist: run `vtp data --out {root}` first")
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: {root} is not a finished `vtp data` output (rerun it to complete)")
    rerun = "rerun `vtp data` with the same arguments to write it again"
    try:
        manifest = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ManifestError(f"{path} is damaged, not JSON ({err}); {rerun}") from None
    if isinstance(manifest, dict) and (lacking := too_old(manifest)):
        raise ManifestError(f"{path}: a dataset of vtp {manifest.get('vtp_version', '0.0')} (schema "
                            f"{manifest.get('schema_version')}), written before vtp recorded its {lacking}, which this "
                            f"vtp reads no longer; `vtp data upgrade {root}` records them (or regenerate it with "
                            "`vtp data`)")
    problem = _structure_problem(manifest)
    if problem:
        raise ManifestError(f"{path} is damaged: {problem}; {rerun}")
    return manifest


def too_old(manifest: dict) -> str:
    """What a dataset.json of an older vtp lacks that every dataset of this one records: its layout
    (``modalities``) and each shard's sha256; "" for a dataset of this vtp's."""
    lacking = [] if MODALITIES_KEY in manifest else ["layout (modalities)"]
    splits = manifest.get("splits")
    if isinstance(splits, dict) and any(isinstance(e, dict) and "shard_sha256" not in e for e in splits.values()):
        lacking.append("shards' sha256")
    return " and ".join(lacking)


def training_seeds(manifest: dict) -> list[int]:
    """Every seed that made a dataset's training data: its own and, for a merged dataset (`vtp data merge`),
    those of the recordings merged in (``seeds``)."""
    if "seeds" in manifest:
        return [int(s) for s in manifest["seeds"]]
    return [int(manifest["seed"])] if "seed" in manifest else []


def _structure_problem(manifest) -> str | None:
    if not isinstance(manifest, dict):
        return f"expected a JSON object, got {type(manifest).__name__}"
    for key, kind in (("schema_version", int), ("splits", dict), ("stats", dict), ("samples", int)):
        if key not in manifest:
            return f"missing key '{key}'"
        if not isinstance(manifest[key], kind):
            return f"'{key}' is not a{'n' if kind is int else ''} {'integer' if kind is int else 'object'}"
    for split in SPLITS:
        entry = manifest["splits"].get(split)
        if not isinstance(entry, dict):
            return f"missing key 'splits.{split}'"
        for key in ("shards", "shard_sizes", "samples", "episodes"):
            if key not in entry:
                return f"missing key 'splits.{split}.{key}'"
        shards, sizes = entry["shards"], entry["shard_sizes"]
        if not (isinstance(shards, list) and all(isinstance(s, str) and "/" not in s for s in shards)):
            return f"'splits.{split}.shards' is not a list of shard names"
        if not (isinstance(sizes, list) and len(sizes) == len(shards)
                and all(isinstance(n, int) and n >= 0 for n in sizes)):
            return f"'splits.{split}.shard_sizes' is not one sample count per shard"
        if sum(sizes) != entry["samples"]:
            return f"'splits.{split}.shard_sizes' sum to {sum(sizes)}, not splits.{split}.samples = {entry['samples']}"
        hashes = entry["shard_sha256"]
        if not (isinstance(hashes, list) and len(hashes) == len(shards)
                and all(isinstance(h, str) and len(h) == 64 for h in hashes)):
            return f"'splits.{split}.shard_sha256' is not one sha256 per shard"
    return None


def shard_table(manifest: dict) -> list[tuple[str, int, str | None]]:
    """(name, samples, sha256) of every shard the manifest lists, split by split."""
    rows = []
    for split in SPLITS:
        entry = manifest["splits"][split]
        rows += list(zip(entry["shards"], entry["shard_sizes"], entry["shard_sha256"]))
    return rows


def verify(root: str | Path, progress: bool = True) -> tuple[dict, list[tuple[str, str]]]:
    """Check every shard of a `vtp data` folder against its dataset.json: sample count, then sha256.

    Returns the manifest and the (shard, what is wrong) of each bad shard; raises as ``read_manifest``.
    """
    from tqdm import tqdm

    root = Path(root)
    manifest = read_manifest(root)
    bad = []
    for name, samples, sha256 in tqdm(shard_table(manifest), unit="shard", desc=f"verify {root}", disable=not progress):
        problem = shard_problem(root / name, samples, sha256)
        if problem:
            bad.append((name, problem))
    return manifest, bad
