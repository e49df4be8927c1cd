"""`vtp data` (generate shards) and `vtp data preview` (a PNG strip of one episode)."""

from __future__ import annotations

import argparse
import sys

from vtp.config import ConfigError


def _generate(argv: list[str]) -> int:
    from vtp.data.config import load_data_config
    from vtp.data.writer import clear, generate

    p = argparse.ArgumentParser(prog="vtp data", description="Simulate the soft finger and write webdataset shards.")
    p.add_argument("--config", help="data config yaml (configs/data/*.yaml); defaults if omitted")
    p.add_argument("--out", default="data/default", help="output folder (default: %(default)s)")
    p.add_argument("--episodes", type=int)
    p.add_argument("--steps", type=int, help="transitions per episode")
    p.add_argument("--workers", type=int, help="parallel simulation processes")
    p.add_argument("--seed", type=int)
    p.add_argument("--overwrite", action="store_true", help="delete what --out holds and start over")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        cfg = load_data_config(a.config, episodes=a.episodes, steps=a.steps, workers=a.workers, seed=a.seed)
        if a.overwrite:
            clear(a.out)
        manifest = generate(cfg, a.out, progress=not a.quiet)
    except ConfigError as err:
        print(f"vtp data: {err}", file=sys.stderr)
        return 2
    counts = ", ".join(f"{s} {v['samples']} ({len(v['shards'])} shards)" for s, v in manifest["splits"].items())
    print(f"wrote {a.out}: {counts}; contact share {manifest['contact_share']:.0%}")
    return 0


def _preview(argv: list[str]) -> int:
    from vtp.data.preview import write_preview

    p = argparse.ArgumentParser(prog="vtp data preview", description="PNG strip of one episode: frames, flow, force.")
    p.add_argument("--data", default="data/small", help="a `vtp data` output folder")
    p.add_argument("--out", default=None, help="PNG path (default: DATA/preview.png)")
    p.add_argument("--split", default="val")
    p.add_argument("--episode", type=int, default=None, help="episode index (default: the split's first)")
    p.add_argument("--frames", type=int, default=10)
    a = p.parse_args(argv)
    path = write_preview(a.data, a.out, split=a.split, episode=a.episode, frames=a.frames)
    print(f"wrote {path}")
    return 0


def main(argv: list[str]) -> int:
    if argv and argv[0] == "preview":
        return _preview(argv[1:])
    return _generate(argv)
