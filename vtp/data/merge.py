"""`vtp data merge --out OUT BASE RECORDING...`: a dataset whose training split adds recorded episodes.

The model-based loop of PlaNet (Hafner et al. 2019): train a model, run the planner with it, add the episodes
it played to the data, train again. `vtp control --record DIR` writes the episodes; this adds them to BASE's
training split. Validation and test stay BASE's, so test metrics stay comparable with BASE's baselines.

OUT is a complete `vtp data` folder that every reader takes as it is (the data module, `vtp baselines`,
`vtp data verify`):
- BASE's shards, hard-linked where the file system allows (else copied), under their own names;
- each recording's shards after them in the training split (``train-NNNNNN.tar`` numbered on), their samples'
  episodes renumbered after BASE's largest episode so that every key stays unique (each sample's meta.json
  keeps what was recorded);
- dataset.json: BASE's, with the training split, its shares and the normalisation statistics recomputed over
  the merged shards' records, ``seeds`` (every seed that made training data: `vtp control` refuses them) and
  ``sources`` (where each part came from).

A recording must come from BASE's scene (its ``sim`` section, the data policy aside: a recording's actions are
the controllers'), the same sample schema and the same simulator revision. A recording named twice, or one
whose episodes are already in BASE (by the content hash of their samples: ``episode_hashes``; BASE's
recorded episodes are those its ``sources`` name), is refused: the same samples twice would weigh them double
and still pass `vtp data verify`.

OUT is written as a temporary folder beside it and renamed when complete: a refused or failed merge (a full
disk included) leaves no OUT behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

from vtp.core.config import ConfigError
from vtp.core.files import OutputError, disk_full, full_error, same_file, unique_suffix, within
from vtp.core.schema import SPLITS, parse_sample_key, sample_key, split_shard_name
from vtp.data.integrity import MANIFEST, RECORDING, read_manifest, sha256_file, training_seeds
from vtp.data.shard_reader import read_samples
from vtp.data.shards import PARTS, TarShardWriter, finish_shard, write_atomic
from vtp.data.stats import SampleStats

MERGED = "merged.json"  # in OUT/.parts: `vtp data` refuses to resume into a merged folder


def read_recording(root: Path) -> dict:
    path = root / RECORDING
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: {root} is not a finished `vtp control --record` folder")
    try:
        return json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{path} is damaged, not JSON ({err})") from None


def _scene_difference(base: dict, recorded: dict, where: str = "sim") -> str | None:
    """The first key (dotted) where two sim sections differ, the data policy aside."""
    for key in sorted(set(base) | set(recorded)):
        if where == "sim" and key == "policy":
            continue
        a, b = base.get(key), recorded.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            inner = _scene_difference(a, b, f"{where}.{key}")
            if inner:
                return inner
        elif a != b:
            return f"{where}.{key}: {a!r} in the dataset, {b!r} in the recording"
    return None


def _check(base: dict, base_root: Path, recording: dict, root: Path) -> None:
    for key in ("schema_version", "simulator_revision"):
        if recording.get(key) != base.get(key):
            raise ConfigError(f"{root}: {key} {recording.get(key)}, {base_root}'s is {base.get(key)}: "
                              "record again with this vtp, or merge into a dataset of the same version")
    difference = _scene_difference(base["config"]["sim"], recording["sim"])
    if difference:
        raise ConfigError(f"{root} was recorded in another scene than {base_root}'s ({difference})")


def _renumbered(root: Path, shard: dict, out: Path, name: str, renumber: dict[int, int]) -> tuple[dict, dict]:
    """Recorded ``shard`` of ``root`` written to ``out/name`` with its episodes renumbered, its statistics
    (which keys do not change) beside it: its name, samples and sha256, and its statistics."""
    path = root / shard["name"]
    if not path.is_file() or sha256_file(path) != shard["sha256"]:
        raise ConfigError(f"{path} is missing or not as recorded (its sha256 differs from {root / RECORDING}'s): "
                          "record again")
    tmp = out / f"{name}.tmp"  # out is the merge's own temporary folder
    writer = TarShardWriter(tmp)
    try:
        for sample in read_samples(path, shard["samples"]):
            episode, step = parse_sample_key(sample.pop("__key__"))
            del sample["__url__"]
            writer.write({"__key__": sample_key(renumber[episode], step), **sample})
    except BaseException:
        writer.discard()
        raise
    writer.close()
    stats = json.loads((root / PARTS / f"{shard['name']}.json").read_text())
    sha256 = finish_shard(out, tmp, name, stats)
    return {"name": name, "samples": shard["samples"], "sha256": sha256}, stats


def _link(source: Path, target: Path) -> None:
    try:
        os.link(source, target)
    except OSError:  # another file system, or links not allowed
        shutil.copy2(source, target)


def episode_hashes(root: Path, shards: list[str]) -> dict[int, str]:
    """The sha256 of each episode's samples in ``root``'s ``shards`` (every member's bytes but the key, in
    order): the same for an episode however its samples were renumbered (its meta.json keeps what was
    recorded)."""
    digests: dict[int, hashlib._Hash] = {}
    for name in shards:
        for sample in read_samples(root / name):
            digest = digests.setdefault(parse_sample_key(sample["__key__"])[0], hashlib.sha256())
            for member in sorted(k for k in sample if not k.startswith("__")):
                data = sample[member]
                digest.update(f"{member}:{len(data)}:".encode())
                digest.update(data)
    return {episode: digest.hexdigest() for episode, digest in digests.items()}


def _refuse_repeats(base: Path, manifest: dict, held: list[tuple[Path, dict]]) -> None:
    """A recording named twice, or whose episodes another recording or BASE holds already: ConfigError."""
    for i, (root, _) in enumerate(held):
        for other, _ in held[:i]:
            if same_file(root, other):
                raise ConfigError(f"{root} is named twice: each recording is merged once")
    seen: dict[str, str] = {}  # episode hash -> where it is
    for source in manifest.get("sources", [])[1:]:  # BASE's recorded episodes (its first source is `vtp data`)
        for episode, digest in episode_hashes(base, source.get("shards", [])).items():
            seen[digest] = f"{base} (episode {episode}, merged from {source.get('root')})"
    for root, recording in held:
        hashes = episode_hashes(root, [s["name"] for s in recording["shards"]])
        for episode, digest in sorted(hashes.items()):
            if digest in seen:
                raise ConfigError(f"{root}'s episode {episode} is already in {seen[digest]}: a recording is "
                                  "merged once (its samples twice would count double)")
        seen.update({digest: f"{root} (episode {episode})" for episode, digest in hashes.items()})


def merge(out: str | Path, base: str | Path, recordings: list[str | Path]) -> dict:
    """Write OUT (see the module's docstring); return its dataset.json. A full disk raises
    vtp.core.files.DiskFullError, and leaves no OUT."""
    out, base = Path(out), Path(base)
    manifest = read_manifest(base)
    if "config" not in manifest:
        raise ConfigError(f"{base} was not simulated by `vtp data` "
                          "(it was imported, or written by vtp.data.DatasetWriter): "
                          "`vtp data merge` adds `vtp control` recordings of the simulated scene "
                          "to the dataset of that scene")
    held = [(Path(r), read_recording(Path(r))) for r in recordings]
    if not held:
        raise ConfigError("name at least one recording (a `vtp control --record` folder) to merge")
    for root, recording in held:
        _check(manifest, base, recording, root)
    for what, folder in [("the base dataset", base), *(("a recording", root) for root, _ in held)]:
        if within(out, folder) or within(folder, out):
            raise OutputError(f"--out {out} is {what} it reads, or lies inside or around it ({folder}): "
                              "pass a new --out")
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"{out} is not empty: pass a new --out")
    _refuse_repeats(base, manifest, held)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{unique_suffix()}.tmp")
    try:
        result = _write(tmp, base, manifest, held)
        if out.exists():
            out.rmdir()  # empty (checked above)
        os.rename(tmp, out)
    except BaseException as err:
        shutil.rmtree(tmp, ignore_errors=True)
        full = full_error(err)
        if full is not None and not isinstance(err, OutputError):
            raise disk_full(full, out) from None
        raise
    return result


def _write(out: Path, base: Path, manifest: dict, held: list[tuple[Path, dict]]) -> dict:
    (out / PARTS).mkdir(parents=True)

    parts: dict[str, list[dict]] = {}
    for split in SPLITS:
        parts[split] = []
        for name in manifest["splits"][split]["shards"]:
            record = base / PARTS / f"{name}.json"
            if not record.is_file():
                raise FileNotFoundError(f"{record} not found: {base}'s shard statistics are needed to merge")
            _link(base / name, out / name)
            shutil.copyfile(record, out / PARTS / f"{name}.json")
            parts[split].append(json.loads(record.read_text()))

    train = dict(manifest["splits"]["train"])
    for key in ("episodes", "shards", "shard_sizes", "shard_sha256"):
        train[key] = list(train.get(key, []))
    next_episode = 1 + max(e for s in SPLITS for e in manifest["splits"][s]["episodes"])
    sources = [{"kind": "vtp data", "root": str(base), "seed": manifest["seed"], "samples": manifest["samples"]}]
    for root, recording in held:
        renumber = {r["episode"]: next_episode + i for i, r in enumerate(recording["episodes"])}
        next_episode += len(renumber)
        new = [_renumbered(root, shard, out, split_shard_name("train", len(train["shards"]) + i), renumber)
               for i, shard in enumerate(recording["shards"])]
        for shard, stats in new:
            train["shards"].append(shard["name"])
            train["shard_sizes"].append(shard["samples"])
            train["shard_sha256"].append(shard["sha256"])
            parts["train"].append(stats)
        train["episodes"] += sorted(renumber.values())
        sources.append({"kind": "vtp control --record", "root": str(root), "seed": recording["seed"],
                        "samples": recording["samples"], "episodes": len(renumber),
                        "tasks": recording.get("tasks"), "controllers": recording.get("controllers"),
                        "ckpt_path": recording.get("ckpt_path"), "shards": [s["name"] for s, _ in new]})

    train_stats = SampleStats.merge(parts["train"])
    total = SampleStats.merge([p for split in SPLITS for p in parts[split]])
    train.update(train_stats.summary())
    seeds = sorted({*training_seeds(manifest), *(r["seed"] for _, r in held)})
    result = {**manifest, "splits": {**manifest["splits"], "train": train}, **total.summary(),
              "stats": train_stats.mean_std(), "seeds": seeds, "sources": sources}
    write_atomic(out / PARTS / MERGED, json.dumps({"sources": sources}))
    write_atomic(out / MANIFEST, json.dumps(result, indent=1))
    return result
