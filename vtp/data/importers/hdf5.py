"""Episodes of one HDF5 file in robomimic's layout (https://robomimic.github.io/docs/datasets/overview.html).

::

    data/demo_N/obs/KEY          an observation: T+1 rows, or T rows with data/demo_N/next_obs/KEY
    data/demo_N/next_obs/KEY     optional: the observation after each transition, T rows
    data/demo_N/actions          the action of each transition, T rows (any name: the mapping's action key)
    data/demo_N/KEY              what else each transition holds (a given flow, per-step meta): T rows
    mask/train, mask/valid, mask/test   optional: the demo names of each split (robomimic writes train and valid)

The episode index is N of ``demo_N``. Needs h5py (``pip install 'vtp[hdf5]'``).

Only what the file itself stores is read. HDF5 can keep a dataset's values elsewhere: an external link
(an object of another file under a name of this one), external raw storage (the values in a file of raw
bytes) and a virtual dataset (a view of other files' datasets). Each names a file the user never gave
(/etc/passwd as readily as a sibling .h5), so each is refused, naming the dataset and the file it points at,
and no switch allows them: robomimic writes none, and a file that has them is made self-contained by copying
the data in, once, where its owner sees what is copied. A soft link stays inside the file and is followed;
one that leads nowhere, or round a loop, is refused. The file's links are all checked before any dataset is
read.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from vtp.data.importers.convert import ImportDataError, Raw
from vtp.data.importers.mapping import ImportMapping

DEMO = re.compile(r"demo_(\d+)")
MASKS = {"train": "train", "valid": "val", "val": "val", "test": "test"}  # robomimic's mask -> vtp's split


def _h5py():
    try:
        import h5py
    except ImportError:
        raise ImportDataError("--format hdf5 needs h5py: pip install 'vtp[hdf5]' (or pip install h5py)") from None
    return h5py


def _no_external_files(h5py):
    """A link access under which HDF5 opens no other file: an external link's file is to be opened by the split
    driver, whose member names (``FILE/``) name a folder, never a file, so the traversal fails before a byte
    of it is read."""
    files = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    files.set_fapl_split(b"/", h5py.h5p.DEFAULT, b"/", h5py.h5p.DEFAULT)
    links = h5py.h5p.create(h5py.h5p.LINK_ACCESS)
    links.set_elink_fapl(files)
    return links


def refuse_outside(file, path: Path) -> None:
    """Raise ImportDataError, one line, where ``file`` (open, at ``path``) links or stores data outside itself or
    holds a soft link that leads nowhere (see the module's docstring). Reads no dataset's values: first every
    link by its own record (H5Lvisit descends along hard links alone), then, none pointing outside, where the
    soft links lead and how each dataset is stored; no call of the walk can open another file."""
    h5py = _h5py()
    sealed = _no_external_files(h5py)
    links: dict[int, list[bytes]] = {}
    file.id.links.visit(lambda name, info: links.setdefault(info.type, []).append(name), info=True)

    def refused(name: bytes, what: str,
                fix: str = f"an import reads only what {path.name} holds itself: copy the data into it"):
        return ImportDataError(f"{path}: {name.decode(errors='replace')} {what}; {fix}")

    for kind, names in links.items():
        if kind == h5py.h5l.TYPE_EXTERNAL:
            target, obj = file.id.links.get_val(names[0], lapl=sealed)
            raise refused(names[0], f"is an external link to {obj.decode(errors='replace')} in {os.fsdecode(target)}")
        if kind not in (h5py.h5l.TYPE_HARD, h5py.h5l.TYPE_SOFT):
            raise refused(names[0], f"is a user-defined link (HDF5 link class {kind}), which an import does not "
                                    "follow")
    for name in links.get(h5py.h5l.TYPE_SOFT, []):
        target = file.id.links.get_val(name, lapl=sealed).decode(errors="replace")
        fix = "point it at an object of the file, or delete it"
        try:
            h5py.h5o.open(file.id, name, lapl=sealed)
        except KeyError:
            raise refused(name, f"is a soft link to {target}, which the file does not hold", fix) from None
        except RuntimeError:  # HDF5's "too many links": the soft links lead round and round
            raise refused(name, f"is a soft link to {target}, which leads back to itself (a loop of soft links)",
                          fix) from None
    for name in links.get(h5py.h5l.TYPE_HARD, []):
        node = h5py.h5o.open(file.id, name, lapl=sealed)
        if not isinstance(node, h5py.h5d.DatasetID):
            continue
        dataset = h5py.Dataset(node)
        if dataset.external:
            raise refused(name, f"keeps its values in {dataset.external[0][0]} (HDF5 external storage)")
        if dataset.is_virtual:
            source = dataset.virtual_sources()[0]
            where = path if source.file_name == "." else source.file_name
            raise refused(name, f"is a virtual dataset of {source.dset_name} in {where}")


class Hdf5Episodes:
    """The demos of ``path`` (see the module's docstring), opened read-only until ``close()``."""

    control_hz = None  # the files record no rate of their actions: the mapping's control_hz alone gives it

    def __init__(self, path: str | Path):
        h5py = _h5py()
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path} not found (--format hdf5 reads one HDF5 file)")
        try:
            self.file = h5py.File(self.path, "r")
        except OSError as err:
            raise ImportDataError(f"{self.path}: not a readable HDF5 file ({err})") from None
        try:
            refuse_outside(self.file, self.path)
        except BaseException:
            self.close()
            raise
        data = self.file.get("data")
        if not isinstance(data, h5py.Group):
            self.close()
            raise ImportDataError(f"{self.path} holds no 'data' group: robomimic's layout is data/demo_N/obs/KEY, "
                                  "data/demo_N/actions")
        found: dict[int, str] = {}
        for name in data:
            match = DEMO.fullmatch(name)
            if match is None:
                self.close()
                raise ImportDataError(f"{self.path}: data/{name}: an episode's group is named demo_N (N its index)")
            if int(match[1]) in found:
                self.close()
                raise ImportDataError(f"{self.path}: data/{name} and data/{found[int(match[1])]} share index "
                                      f"{int(match[1])}")
            found[int(match[1])] = name
        self.names = sorted(found.items())

    def episodes(self) -> list[tuple[int, str]]:
        """(index, demo name) of every demo, ascending."""
        return self.names

    def splits(self) -> dict[str, str] | None:
        """demo name -> its split by the file's masks; None where the file has no mask of train, valid, test."""
        masks = self.file.get("mask")
        if masks is None or not any(m in masks for m in MASKS):
            return None
        out: dict[str, str] = {}
        names = {name for _, name in self.names}
        for mask, split in MASKS.items():
            if mask not in masks:
                continue
            for raw in np.asarray(masks[mask][()]).reshape(-1):
                name = raw.decode() if isinstance(raw, bytes) else str(raw)
                if name not in names:
                    raise ImportDataError(f"{self.path}: mask/{mask} names {name}, which data holds not")
                if out.get(name, split) != split:
                    raise ImportDataError(f"{self.path}: {name} is in two split masks ({out[name]} and {split})")
                out[name] = split
        if unnamed := [name for _, name in self.names if name not in out]:
            raise ImportDataError(f"{self.path}: {unnamed[0]} is in no split mask (mask/train, mask/valid, "
                                  "mask/test): write it into one, or set `split: random` in the mapping")
        return out

    def locate(self, name: str, key: str, kind: str) -> str:
        folder = {"obs": "obs/", "next": "next_obs/", "step": ""}[kind]
        return f"{self.path}: data/{name}/{folder}{key}"

    def read(self, index: int, name: str, mapping: ImportMapping) -> Raw:
        """The arrays the mapping declares of demo ``name`` (those the demo has)."""
        group = self.file["data"][name]
        obs, nxt = group.get("obs"), group.get("next_obs")
        held = {"obs": sorted(obs) if isinstance(obs, _h5py().Group) else [],
                "step": sorted(k for k in group if k not in ("obs", "next_obs"))}
        raw = Raw(name, index, locate=lambda key, kind: self.locate(name, key, kind), held=held)
        for keys in mapping.observations().values():
            for key in keys:
                if obs is not None and key in obs:
                    raw.now[key] = self._array(obs[key], raw.locate(key, "obs"))
                if nxt is not None and key in nxt:
                    raw.next[key] = self._array(nxt[key], raw.locate(key, "next"))
        for key in mapping.transitions().values():
            if key in group:
                raw.per_step[key] = self._array(group[key], raw.locate(key, "step"))
        return raw

    @staticmethod
    def _array(node, where: str) -> np.ndarray:
        if not isinstance(node, _h5py().Dataset):
            raise ImportDataError(f"{where} is a group, not an array")
        try:
            return np.asarray(node[()])
        except (OSError, TypeError, ValueError) as err:
            raise ImportDataError(f"{where}: unreadable ({err})") from None

    def close(self) -> None:
        self.file.close()
