"""`vtp data import`: another robot's episodes (robomimic HDF5, a folder of npz, a LeRobot dataset) into a vtp
dataset, by a mapping.

The mapping (vtp.data.importers.mapping, docs/guides/own-robot.md) says which arrays are which modality and
in which units; the readers (``hdf5``, ``npz``, ``lerobot``) give each episode's arrays; ``convert`` turns
them into what [`DatasetWriter`][vtp.data.dataset_writer.DatasetWriter] takes, which checks them and writes
the shards and dataset.json. ``export`` writes a vtp dataset back out as HDF5 or npz episodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vtp.core.files import OutputError, within
from vtp.core.image_size import ENCODER_LAYERS, nearest_image_size
from vtp.core.schema import SPLITS
from vtp.data.dataset_writer import DatasetWriter, EpisodeError, refuse_out
from vtp.data.importers import convert
from vtp.data.importers.convert import ImportDataError
from vtp.data.importers.mapping import ImportMapping, MappingError, load_mapping

__all__ = ["FORMATS", "ImportDataError", "Imported", "MappingError", "import_dataset", "load_mapping"]
FORMATS = ("hdf5", "npz", "lerobot")
"""The formats `vtp data import --format` reads: robomimic's HDF5 file, a folder of .npz files, or a LeRobot
dataset's folder."""


@dataclass
class Imported:
    """What an import wrote.

    Args:
        manifest: the content of the dataset.json written.
        skipped: the episodes skipped for what they lack (``missing: skip``): episode, name and the key missing.
        split: how the splits were made: "random", "file", or the file's with the rest drawn from its training
            episodes.
        notes: what the import chose for the user to know, a line each (the camera's size where the mapping
            gives none).
    """

    manifest: dict
    skipped: list[dict] = field(default_factory=list)
    split: str = "random"
    notes: list[str] = field(default_factory=list)


def _reader(format: str, source: Path):
    if format == "hdf5":
        from vtp.data.importers.hdf5 import Hdf5Episodes

        return Hdf5Episodes(source)
    if format == "npz":
        from vtp.data.importers.npz import NpzEpisodes

        return NpzEpisodes(source)
    if format == "lerobot":
        from vtp.data.importers.lerobot import LeRobotEpisodes

        return LeRobotEpisodes(source)
    raise MappingError(f"--format {format!r}: one of {', '.join(FORMATS)}")


def assign_splits(file_splits: dict[str, str] | None, names: list[tuple[int, str]],
                  mapping: ImportMapping) -> tuple[dict[str, str], str]:
    """Each episode's split by the file's (its masks or split arrays), and how they were made. A split the file
    names no episode of (robomimic writes train and valid masks only) is drawn from the file's training
    episodes, by the mapping's split_fractions and seed; no file split: {} (DatasetWriter draws them all)."""
    if mapping.split == "random" or file_splits is None:
        return {}, "random"
    out = dict(file_splits)
    lacking = [s for s in SPLITS if s not in set(out.values())]
    if "train" in lacking:
        raise ImportDataError("the file's splits name no training episode: set `split: random` in the mapping")
    if not lacking:
        return out, "file"
    train = [name for _, name in names if out[name] == "train"]
    order = np.random.default_rng(np.random.SeedSequence([mapping.seed, 2**31 + 1])).permutation(len(train))
    start = 0
    for split in lacking:
        n = max(1, int(round(mapping.split_fractions[split] * len(names))))
        for j in order[start : start + n]:
            out[train[j]] = split
        start += n
    if start >= len(train):
        raise ImportDataError(f"the file names no {' or '.join(lacking)} episode, and its {len(train)} training "
                              "episodes are too few to draw them from: set `split: random` in the mapping")
    return out, f"file, {' and '.join(lacking)} drawn from its training episodes"


def import_dataset(format: str, source: str | Path, mapping: str | Path | ImportMapping, out: str | Path,
                   overwrite: bool = False, progress: bool = True, shard_size: int | None = None,
                   min_shards: int | None = None) -> Imported:
    """Import another robot's episodes into a vtp dataset, as `vtp data import` does; a failure leaves no ``out``.

    Args:
        format: "hdf5" (robomimic's layout), "npz" (a folder of one file per episode) or "lerobot" (a LeRobot
            dataset's folder: meta/info.json, data/, videos/).
        source: the HDF5 file, the folder of .npz files, or the LeRobot dataset's folder.
        mapping: the mapping's yaml file, or one read with [`load_mapping`][vtp.data.importers.mapping.load_mapping].
        out: the dataset folder to write; neither the data nor the mapping, nor inside or around them.
        overwrite: replace an existing vtp dataset at ``out``.
        progress: a progress bar over the episodes.
        shard_size: samples per shard; None: the mapping's.
        min_shards: shards per split at least; None: the mapping's.

    Returns:
        What was written: dataset.json's content, the episodes skipped and how the splits were made.

    Raises:
        MappingError: an unknown format, or a mapping that cannot say what the data are.
        ImportDataError: an episode that lacks what the mapping declares, or whose arrays do not fit, in one line
            naming the file, the episode and the array.
        OutputError: an ``out`` that may not be written.
    """
    from tqdm import tqdm

    mapping = mapping if isinstance(mapping, ImportMapping) else load_mapping(mapping)
    source, out = Path(source), Path(out)
    for what, path in (("the data", source), ("the mapping", mapping.path)):
        if within(out, path) or within(path, out):
            raise OutputError(f"--out {out} is {what} it reads, or lies inside or around it ({path}): name another "
                              "--out")
    refuse_out(out, overwrite)
    reader = _reader(format, source)
    writer, bar = None, None
    try:
        names = reader.episodes()
        splits, how = assign_splits(reader.splits() if mapping.split == "file" else None, names, mapping)
        record = {"format": format, "file": str(source.resolve()), "mapping_file": str(mapping.path.resolve()),
                  "mapping": mapping.content, "split": how}
        control_hz = mapping.control_hz or reader.control_hz
        origin = {"import": record, **({"control_hz": control_hz} if control_hz else {})}
        skipped: list[dict] = []
        notes: list[str] = []
        bar = tqdm(names, unit="episode", desc=f"vtp data import {source}", disable=not progress)
        for index, name in bar:
            raw = reader.read(index, name, mapping)
            if lacking := convert.missing(raw, mapping):
                key, kind = lacking[0]
                if mapping.missing == "skip":
                    skipped.append({"episode": index, "name": name, "missing": raw.locate(key, kind)})
                    continue
                raise ImportDataError(f"{raw.locate(key, kind)} not found: episode {index} lacks what the mapping "
                                      f"declares; {convert.nearest_held(raw, key, kind)}: correct the mapping's key, "
                                      "or set `missing: skip` to skip the episodes that lack it")
            if writer is None:
                first = convert.widths(raw, mapping)
                layout, factors = _layout(raw, mapping, first, notes)
                writer = DatasetWriter(out, layout, mapping.split_fractions, mapping.seed,
                                       shard_size or mapping.shard_size, min_shards or mapping.min_shards,
                                       mapping.flow_mode, origin, overwrite=overwrite, progress=progress)
            for key, width in convert.widths(raw, mapping).items():
                if width != first[key]:
                    kind = "step" if key == mapping.action.keys[0] else "obs"
                    raise ImportDataError(f"{raw.locate(key, kind)} has {width} channels, the first episode's "
                                          f"{first[key]}: every episode holds the same")
            arrays, meta = convert.arrays(raw, mapping, factors)
            try:
                writer.add_episode(arrays, episode=index, split=splits.get(name), meta=meta)
            except EpisodeError as err:
                where = convert.sources(raw, mapping, err.array)
                raise ImportDataError(f"{err}" + (f" ({where})" if where else "")) from None
        if writer is None:
            raise ImportDataError(f"{source}: every one of its {len(names)} episodes lacks what the mapping declares "
                                  f"(the first: {skipped[0]['missing']})" if skipped else f"{source}: no episode")
        record |= {"episodes": len(names) - len(skipped), "skipped": skipped}
        manifest = writer.close()
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        if bar is not None:
            bar.close()
        reader.close()
    return Imported(manifest, skipped, how, notes)


def _layout(raw: convert.Raw, mapping: ImportMapping, widths: dict[str, int], notes: list[str]):
    """The layout of the first episode imported: its widths, and where the mapping gives no image size, the size
    the image encoder takes nearest to the source's smaller side (said in ``notes`` where it differs)."""
    if mapping.image is not None and mapping.image_size is None:
        image = raw.now[mapping.image]
        if image.ndim != 4:
            raise ImportDataError(f"{raw.locate(mapping.image, 'obs')} has shape {image.shape}: images are "
                                  "(T, H, W, 3)")
        height, width = map(int, image.shape[1:3])
        mapping.image_size = nearest_image_size(min(height, width))
        if (height, width) != (mapping.image_size, mapping.image_size):
            notes.append(f"camera images {height}x{width} resized to {mapping.image_size}x{mapping.image_size} (the "
                         f"encoder takes multiples of {2**ENCODER_LAYERS}; set image.size in the mapping to choose)")
    return mapping.layout(widths, raw.names)
