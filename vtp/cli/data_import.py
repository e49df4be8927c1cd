"""`vtp data import` (another robot's episodes into a vtp dataset, vtp.data.importers) and `vtp data export`
(a vtp dataset out as HDF5 or npz episodes, vtp.data.importers.export)."""

from __future__ import annotations

import sys

from vtp.cli.args import ArgumentParser, integer
from vtp.core.config import ConfigError


def _fail(prog: str, err: BaseException) -> int:
    print(f"{prog}: {' '.join(str(err).split())}", file=sys.stderr)
    return 2


def _count(n: int, what: str) -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


def import_main(argv: list[str]) -> int:
    from vtp.core.files import OutputError
    from vtp.data.importers import FORMATS, import_dataset

    p = ArgumentParser(
        prog="vtp data import",
        description="Import a robot's episodes into a vtp dataset: webdataset shards and dataset.json as `vtp data` "
                    "writes them, its layout (channels, units, camera size) from the mapping. SOURCE is one HDF5 "
                    "file in robomimic's layout (data/demo_N/obs/KEY, data/demo_N/actions, mask/train ...), a "
                    "folder of .npz files, one per episode, or a LeRobot dataset's folder (meta/info.json, "
                    "data/chunk-*/*.parquet, videos/). Bad input: one line on stderr, exit 2, nothing left at --out.",
        epilog="The mapping's keys and both layouts: docs/guides/own-robot.md; examples: configs/import/. Then "
               "`vtp data verify DIR` and `vtp fit --config configs/vision_prop.yaml --data.init_args.root DIR`.")
    p.add_argument("source", help="the HDF5 file (--format hdf5), the folder of .npz files (--format npz) or the "
                                  "LeRobot dataset's folder (--format lerobot)")
    p.add_argument("--format", required=True, choices=FORMATS, help="how SOURCE holds the episodes")
    p.add_argument("--mapping", required=True, help="the yaml mapping: which arrays are which modality, their units")
    p.add_argument("--out", required=True, help="a new folder for the dataset")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it is a vtp dataset already")
    p.add_argument("--shard_size", type=integer(min=1), default=None,
                   help="samples per shard, about (default: the mapping's, else 1000)")
    p.add_argument("--min_shards", type=integer(min=1), default=None,
                   help="shards per split at least (default: the mapping's, else 4)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        done = import_dataset(a.format, a.source, a.mapping, a.out, overwrite=a.overwrite, progress=not a.quiet,
                              shard_size=a.shard_size, min_shards=a.min_shards)
    except (ConfigError, OutputError, OSError, ValueError) as err:  # ValueError: a bad episode, layout or mapping
        return _fail("vtp data import", err)
    except KeyboardInterrupt:
        print(f"vtp data import: interrupted; nothing was written to {a.out}", file=sys.stderr)
        return 130
    for note in done.notes:
        print(note)
    m = done.manifest
    counts = ", ".join(f"{s} {v['samples']} ({_count(len(v['episodes']), 'episode')}, "
                       f"{_count(len(v['shards']), 'shard')})" for s, v in m["splits"].items())
    line = f"wrote {a.out}: {counts}; splits: {done.split}"
    if "force" in m["modalities"]:
        line += f"; contact share {m['contact_share']:.0%}"
    if done.skipped:
        line += f"; skipped {_count(len(done.skipped), 'episode')} lacking a declared array: " + ", ".join(
            f"{s['name']} ({s['missing'].rsplit(': ', 1)[-1]})" for s in done.skipped[:5]) + (
            ", ..." if len(done.skipped) > 5 else "")
    print(line)
    return 0


def export_main(argv: list[str]) -> int:
    from vtp.core.files import OutputError
    from vtp.data.importers.export import FORMATS, export_episodes

    p = ArgumentParser(
        prog="vtp data export",
        description="Write a vtp dataset out as episodes: one HDF5 file in robomimic's layout, or a folder of .npz "
                    "files, with its splits (mask/train, mask/valid, mask/test; each file's split). `vtp data import "
                    "--mapping configs/import/vtp_sim.yaml` reads them back into the same samples.")
    p.add_argument("data", help="a vtp dataset folder (holds dataset.json)")
    p.add_argument("--format", required=True, choices=FORMATS)
    p.add_argument("--out", required=True, help="the .hdf5 file (--format hdf5) or the folder (--format npz) to write")
    p.add_argument("--overwrite", action="store_true", help="replace --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        done = export_episodes(a.data, a.out, a.format, overwrite=a.overwrite, progress=not a.quiet)
    except (ConfigError, OutputError, OSError, ValueError) as err:
        return _fail("vtp data export", err)
    counts = ", ".join(f"{s} {_count(n, 'episode')}" for s, n in done["episodes"].items())
    print(f"wrote {a.out}: {counts}")
    return 0
