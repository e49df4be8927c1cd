"""Episodes of one HDF5 file in robomimic's layout (https://robomimic.github.io/docs/datasets/overview.html).

::

    data/demo_N/obs/KEY          an observation: T+1 rows, or T rows with data/demo_N/next_obs/KEY
    data/demo_N/next_obs/KEY     optional: the observation after each transition, T rows
    data/demo_N/actions          the action of each transition, T rows (any name: the mapping's action key)
    data/demo_N/KEY              what else each transition holds (a given flow, per-step meta): T rows
    mask/train, mask/valid, mask/test   optional: the demo names of each split (robomimic writes train and valid)

The episode index is N of ``demo_N``. Needs h5py (``pip install 'vtp[hdf5]'``).
"""

from __future__ import annotations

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


class Hdf5Episodes:
    """The demos of ``path`` (see the module's docstring), opened read-only until ``close()``."""

    def __init__(self, path: str | Path):
        h5py = _h5py()
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path} not found (--format hdf5 reads one HDF5 file)")
        try:
            self.file = h5py.File(self.path, "r")
        except OSError as err:
            raise ImportDataError(f"{self.path}: not a readable HDF5 file ({err})") from None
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
        raw = Raw(name, index, locate=lambda key, kind: self.locate(name, key, kind))
        obs, nxt = group.get("obs"), group.get("next_obs")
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
