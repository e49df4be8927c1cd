"""Episodes of a folder of ``.npz`` files, one per episode, each named with its index (``episode_000012.npz``).

::

    KEY          an observation: T+1 rows, or T rows with next_KEY
    next_KEY     optional: the observation after each transition, T rows
    actions      the action of each transition, T rows (any name: the mapping's action key)
    KEY          what else each transition holds (a given flow, per-step meta as JSON strings): T rows
    split        optional: "train", "val" or "test", the episode's split (all files or none)

The episode index is the number the file's name ends with. Pickled (object) arrays are refused.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np

from vtp.data.importers.convert import ImportDataError, Raw
from vtp.data.importers.mapping import ImportMapping

INDEX = re.compile(r"(\d+)$")
SPLITS = {"train": "train", "val": "val", "valid": "val", "validation": "val", "test": "test"}


class NpzEpisodes:
    """The episode files of ``folder`` (see the module's docstring)."""

    control_hz = None  # the files record no rate of their actions: the mapping's control_hz alone gives it

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise FileNotFoundError(f"{self.folder} is not a folder (--format npz reads a folder of .npz files, one "
                                    "per episode)")
        found: dict[int, str] = {}
        for path in sorted(self.folder.glob("*.npz")):
            match = INDEX.search(path.stem)
            if match is None:
                raise ImportDataError(f"{path}: an episode's file is named with its index (episode_000012.npz)")
            if int(match[1]) in found:
                raise ImportDataError(f"{path} and {found[int(match[1])]} share episode index {int(match[1])}")
            found[int(match[1])] = path.name
        if not found:
            raise ImportDataError(f"{self.folder} holds no .npz file")
        self.names = sorted(found.items())

    def episodes(self) -> list[tuple[int, str]]:
        """(index, file name) of every episode, ascending."""
        return self.names

    def _open(self, name: str):
        try:
            return np.load(self.folder / name, allow_pickle=False)
        except (OSError, ValueError, zipfile.BadZipFile) as err:
            raise ImportDataError(f"{self.folder / name}: not a readable .npz file ({err})") from None

    def _array(self, held, name: str, key: str) -> np.ndarray:
        """Array ``key`` of the open episode file ``name``; an object array is refused, since only unpickling
        loads one, and that runs code the file holds."""
        try:
            return held[key]
        except (OSError, ValueError, zipfile.BadZipFile) as err:
            if "allow_pickle" in str(err):  # numpy's refusal of an object array
                raise ImportDataError(f"{self.folder / name}: {key} is an object array, which is not loaded since "
                                      "unpickling it would run code from the file: save it as numbers or strings "
                                      "(np.asarray(value, dtype=str), not dtype=object)") from None
            raise ImportDataError(f"{self.folder / name}: {key}: unreadable ({err})") from None

    def splits(self) -> dict[str, str] | None:
        """file name -> its split by its ``split`` array; None where no file has one."""
        out: dict[str, str] = {}
        for _, name in self.names:
            with self._open(name) as held:
                if "split" in held.files:
                    values = np.asarray(self._array(held, name, "split")).reshape(-1)
                    value = str(values[0]) if values.size else ""
                    if value not in SPLITS:
                        raise ImportDataError(f"{self.folder / name}: split {value!r}, one of train, val, test")
                    out[name] = SPLITS[value]
        if not out:
            return None
        if unnamed := [name for _, name in self.names if name not in out]:
            raise ImportDataError(f"{self.folder / unnamed[0]} has no split array and other files have: give every "
                                  "file one, or set `split: random` in the mapping")
        return out

    def locate(self, name: str, key: str, kind: str) -> str:
        return f"{self.folder / name}: {'next_' if kind == 'next' else ''}{key}"

    def read(self, index: int, name: str, mapping: ImportMapping) -> Raw:
        """The arrays the mapping declares of episode file ``name`` (those it has)."""
        with self._open(name) as held:
            keys = sorted(k for k in held.files if not k.startswith("next_") and k != "split")
            raw = Raw(name, index, locate=lambda key, kind: self.locate(name, key, kind),
                      held={"obs": keys, "step": keys})
            for keys in mapping.observations().values():
                for key in keys:
                    if key in held.files:
                        raw.now[key] = self._array(held, name, key)
                    if f"next_{key}" in held.files:
                        raw.next[key] = self._array(held, name, f"next_{key}")
            for key in mapping.transitions().values():
                if key in held.files:
                    raw.per_step[key] = self._array(held, name, key)
        return raw

    def close(self) -> None:
        pass
