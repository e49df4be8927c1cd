"""A vtp dataset written out as episodes: one HDF5 file in robomimic's layout, or a folder of .npz files.

Each episode is written as `vtp data import` reads it (vtp.data.importers.hdf5, vtp.data.importers.npz), in
the explicit form that holds exactly what the samples hold: ``obs/KEY`` and ``next_obs/KEY`` of T rows for
the states (proprio, force, rgb, object_force; object_distance at t only), ``actions`` (T rows), ``flow``
(T rows, float16) and ``meta`` (each sample's meta.json, a JSON string per step), with the splits (HDF5:
``mask/train``, ``mask/valid``, ``mask/test``; npz: each file's ``split``). configs/import/vtp_sim.yaml is the
mapping that imports it back into the same samples. The dataset's layout goes along as JSON (HDF5: the
``data`` group's ``vtp_layout`` attribute; npz: ``layout.json`` in the folder) for people to read.

The HDF5 file also holds what robomimic's own readers (``SequenceDataset``, ``get_env_metadata_from_dataset``)
need beyond that: ``data.attrs["env_args"]`` and ``["total"]``, each demo's ``num_samples``, its ``rewards``
(none recorded: 0) and ``dones`` (1 at its last transition), and a ``next_obs`` twin of every ``obs`` key:
``next_obs/object_distance`` is the next step's distance, NaN after the last transition (vtp records none
there), as vtp's own next_object_distance is. vtp's data come from no environment robomimic can create, so
``env_args`` names the robot under robomimic's generic gym type: train there with rollouts off.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from vtp.core.files import OutputError, atomic_path, disk_full, full_error, refuse_existing, unique_suffix, within
from vtp.core.schema import SPLITS, parse_sample_key
from vtp.data.dataset_layout import layout_of
from vtp.data.integrity import read_manifest
from vtp.data.shard_reader import NpyDecoder, read_samples

FORMATS = ("hdf5", "npz")
STATES = ("proprio", "force", "rgb", "object_force")  # obs and next_obs
AT_T = ("object_distance",)
MASK_OF = {"train": "train", "val": "valid", "test": "test"}  # vtp's split -> robomimic's mask
GYM_TYPE = 2  # robomimic.envs.env_base.EnvType.GYM_TYPE


def episodes(root: str | Path) -> Iterator[tuple[str, int, dict[str, np.ndarray]]]:
    """(split, episode, its files stacked: ``proprio`` [T, P], ..., ``meta`` [T] JSON strings) of every episode
    of the dataset ``root``, split by split, in stored order."""
    root = Path(root)
    manifest = read_manifest(root)
    decode = NpyDecoder()
    for split in SPLITS:
        current, rows = None, {}
        for shard in manifest["splits"][split]["shards"]:
            for sample in read_samples(root / shard):
                episode, step = parse_sample_key(sample["__key__"])
                if episode != current:
                    if current is not None:
                        yield split, current, _stacked(rows)
                    current, rows = episode, {}
                for key, data in sample.items():
                    if key.startswith("__"):
                        continue
                    value = bytes(data).decode() if key.endswith(".json") else np.array(decode(data))
                    rows.setdefault(key, []).append(value)
        if current is not None:
            yield split, current, _stacked(rows)


def _stacked(rows: dict[str, list]) -> dict[str, np.ndarray]:
    out = {key.rsplit(".", 1)[0]: (np.array(v, dtype=str) if key.endswith(".json") else np.stack(v))
           for key, v in rows.items()}
    out["meta"] = out.pop("meta")
    return out


def _arrays(files: dict[str, np.ndarray]) -> tuple[dict, dict, dict]:
    """(obs, next_obs, per transition) of one episode's stacked files."""
    obs = {k: files[k] for k in (*STATES, *AT_T) if k in files}
    nxt = {k: files[f"next_{k}"] for k in STATES if f"next_{k}" in files}
    steps = {"actions": files["action"], "meta": files["meta"], **({"flow": files["flow"]} if "flow" in files else {})}
    return obs, nxt, steps


def export_episodes(data_dir: str | Path, out: str | Path, format: str = "hdf5", overwrite: bool = False,
                    progress: bool = False) -> dict:
    """Write the dataset ``data_dir`` as episodes to ``out`` (an .hdf5 file, or a folder for npz); return what
    was written: ``{"episodes": {split: count}, "out": out}``. An existing ``out`` is refused unless
    ``overwrite``; a failure leaves none."""
    from tqdm import tqdm

    if format not in FORMATS:
        raise ValueError(f"format {format!r}: one of {', '.join(FORMATS)}")
    data_dir, out = Path(data_dir), Path(out)
    if within(out, data_dir) or within(data_dir, out):
        raise OutputError(f"--out {out} is the dataset it reads, or lies inside or around it: name another --out")
    manifest = read_manifest(data_dir)
    layout = layout_of(manifest, str(data_dir / "dataset.json"))
    counts = {s: len(manifest["splits"][s]["episodes"]) for s in SPLITS}
    items = tqdm(episodes(data_dir), total=sum(counts.values()), unit="episode", desc=f"export {out}",
                 disable=not progress)
    if format == "hdf5":
        refuse_existing(out, overwrite)
        env = {"env_name": f"vtp: {layout.robot or data_dir.name}", "type": GYM_TYPE, "env_kwargs": {}}
        _write_hdf5(out, items, json.dumps(layout.to_json()), json.dumps(env))
    else:
        _write_npz(out, items, json.dumps(layout.to_json(), indent=1), overwrite)
    return {"episodes": counts, "out": str(out)}


def _next_at_t(now: np.ndarray) -> np.ndarray:
    """The state after each transition of a state recorded at t only: the next row, NaN after the last."""
    return np.concatenate([now[1:], np.full_like(now[:1], np.nan)])


def _write_hdf5(out: Path, items, layout: str, env_args: str) -> None:
    from vtp.data.importers.hdf5 import _h5py

    h5py = _h5py()
    masks: dict[str, list[str]] = {s: [] for s in SPLITS}
    with atomic_path(out) as tmp, h5py.File(tmp, "w") as f:
        data = f.create_group("data")
        total = 0
        for split, episode, files in items:
            obs, nxt, steps = _arrays(files)
            nxt |= {k: _next_at_t(obs[k]) for k in AT_T if k in obs}
            n = len(steps["actions"])
            steps |= {"rewards": np.zeros(n), "dones": (np.arange(n) == n - 1).astype(np.int64)}
            demo = data.create_group(f"demo_{episode}")
            for group, arrays in (("obs", obs), ("next_obs", nxt)):
                for key, value in arrays.items():
                    demo.create_dataset(f"{group}/{key}", data=value)
            for key, value in steps.items():
                demo.create_dataset(key, data=value.astype(h5py.string_dtype()) if key == "meta" else value)
            demo.attrs["num_samples"] = n
            total += n
            masks[split].append(f"demo_{episode}")
        data.attrs["total"] = total
        data.attrs["env_args"] = env_args
        data.attrs["vtp_layout"] = layout
        for split, names in masks.items():
            f.create_dataset(f"mask/{MASK_OF[split]}", data=np.array(names, dtype="S"))


def _write_npz(out: Path, items, layout: str, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file: --format npz writes a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise OutputError(f"{out} exists: pass --overwrite to replace it, or name another --out")
        if any(p.suffix not in (".npz", ".json") for p in out.iterdir()):
            raise OutputError(f"{out} holds other files than episodes: it is not replaced; name another --out")
    tmp = out.with_name(f".{out.name}.{unique_suffix()}.tmp")
    writing = out  # the file being written, under the name it is to have: a full disk's error names it
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp.mkdir()
        for split, episode, files in items:
            obs, nxt, steps = _arrays(files)
            arrays = {**obs, **{f"next_{k}": v for k, v in nxt.items()}, **steps, "split": np.array(split)}
            writing = out / f"episode_{episode:06d}.npz"
            with open(tmp / writing.name, "wb") as fh:
                np.savez(fh, **arrays)
        writing = out / "layout.json"
        (tmp / writing.name).write_text(layout)
        old = None
        if out.exists():
            old = out.with_name(f".{out.name}.{unique_suffix()}.old")
            os.rename(out, old)
        os.rename(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException as err:
        shutil.rmtree(tmp, ignore_errors=True)
        full = full_error(err)
        if full is not None and not isinstance(err, OutputError):
            raise disk_full(full, writing) from None
        raise
