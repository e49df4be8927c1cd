"""`vtp data` (generate shards), `vtp data preview` (a PNG strip of one episode), `vtp data verify`
(every shard checked against dataset.json), `vtp data upgrade` (an older dataset's layout and shard sha256s
recorded, vtp.data.upgrade), `vtp data merge` (recorded control episodes added to a dataset's
training split, vtp.data.merge) and `vtp data floor` (the next-force error the scene leaves to chance,
vtp.evaluation.force_floor); `vtp data import` and `vtp data export` (another robot's episodes in, a dataset's
out as HDF5 or npz episodes) are vtp.cli.data_import's. Each is a function of the arguments after its verb,
returning the exit code, which vtp.cli.verbs names."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vtp.cli.args import ArgumentParser, cpu_limit, integer, number, per_cpu_reason
from vtp.core.config import ConfigError
from vtp.data.config import MAX_EPISODES, MAX_SAMPLES, MAX_SEED, MAX_STEPS, MAX_WORKERS


def _part(text: str) -> tuple[int, int]:
    k, sep, n = text.partition("/")
    if not (sep and k.isdigit() and n.isdigit() and 1 <= int(k) <= int(n)):
        raise argparse.ArgumentTypeError(f"expected K/N with 1 <= K <= N, got '{text}'")
    return int(k), int(n)


def _summary(out: str, manifest: dict) -> str:
    counts = ", ".join(f"{s} {v['samples']} ({len(v['shards'])} shards)" for s, v in manifest["splits"].items())
    return f"wrote {out}: {counts}; contact share {manifest['contact_share']:.0%}"


def _check_launcher(a: argparse.Namespace, workers: int) -> None:
    """Refuse, before anything is written, what the launcher cannot run: --ray_address without --launcher ray,
    more local processes than this machine runs (``workers``: the config's), Ray missing, or no cluster that
    answers at --ray_address."""
    from vtp.data.ray_launcher import require_ray

    if a.ray_address and a.launcher != "ray":
        raise ConfigError("--ray_address is for --launcher ray")
    if a.launcher == "local" and workers > cpu_limit():
        origin = f"--workers {workers}" if a.workers else f"{a.config}: config key 'workers': {workers}"
        raise ConfigError(f"{origin} is above the maximum {cpu_limit()} for --launcher local ({per_cpu_reason()}); "
                          "--launcher ray runs more, over a cluster")
    if a.launcher == "ray":
        require_ray(a.ray_address)


def generate(argv: list[str]) -> int:
    from vtp.core.files import OutputError, one_line_os_error
    from vtp.data.config import load_data_config
    from vtp.data.ray_launcher import CONNECT_TIMEOUT_S, LauncherError
    from vtp.data.writer import PARTS, IncompleteError, SimulationError, clear, finalize, generate

    p = ArgumentParser(
        prog="vtp data", description="Simulate the soft finger and write webdataset shards.",
        epilog="Over several machines: run `vtp data ... --part K/N` for K = 1..N, each with the same config and a "
               "shared --out. Each writes its own shards; the last to finish writes dataset.json, or run "
               "`vtp data --finalize --out DIR` once they all have.")
    p.add_argument("--config", help="data config yaml (configs/data/*.yaml); defaults if omitted")
    p.add_argument("--out", default="data/default", help="output folder (default: %(default)s)")
    p.add_argument("--episodes", type=integer(min=1, max=MAX_EPISODES, why="the episodes' order is drawn in memory"),
                   help=f"episodes of the run, at most {MAX_EPISODES} (and episodes x steps at most {MAX_SAMPLES})")
    p.add_argument("--steps", type=integer(min=2, max=MAX_STEPS, why="an episode is held whole in memory"),
                   help=f"transitions per episode, at most {MAX_STEPS}")
    p.add_argument("--workers", type=integer(min=1, max=MAX_WORKERS, why="processes or Ray tasks at once"),
                   help=f"parallel simulation processes, at most {cpu_limit()} here ({per_cpu_reason()}); with "
                        f"--launcher ray, Ray tasks at once, at most {MAX_WORKERS}")
    p.add_argument("--seed", type=integer(min=0, max=MAX_SEED, why="seeds are 32-bit"), help=f"at most {MAX_SEED}")
    p.add_argument("--part", type=_part, default=(1, 1), metavar="K/N",
                   help="write only part K of N of the shards (the same bytes a single run writes for them)")
    p.add_argument("--finalize", action="store_true",
                   help="only write dataset.json from the shards in --out, once every part has written its own "
                        "(the config is the one they were made with unless --config is given)")
    p.add_argument("--launcher", choices=("local", "ray"), default="local",
                   help="local: --workers processes of this machine; ray: Ray tasks, at most --workers at a time, on "
                        "the cluster at --ray_address or a local Ray (pip install 'vtp[ray]'); the same bytes "
                        "either way (default: %(default)s)")
    p.add_argument("--ray_address", default=None, metavar="ADDRESS",
                   help="with --launcher ray: the cluster to join (host:port, ray://host:10001 or auto; default: a "
                        "Ray this process runs already, or a new local one); its host must answer at the port within "
                        f"{CONNECT_TIMEOUT_S} s")
    p.add_argument("--oracle_state", action="store_true",
                   help="also log the simulator's state at t in each sample (box poses and velocities, the joints' "
                        "friction state, the contacts: vtp.sim.oracle), for `vtp budget`; the config key "
                        "oracle_state: true does the same")
    p.add_argument("--overwrite", action="store_true", help="delete what --out holds and start over")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    oracle = True if a.oracle_state else None  # None: the config's
    try:
        if a.finalize:
            if a.overwrite or a.part != (1, 1):
                raise ConfigError("--finalize writes dataset.json from the shards there are: no --overwrite, no --part")
            cfg = None  # the config the shards were made with, from their record
            if a.config:
                cfg = load_data_config(a.config, episodes=a.episodes, steps=a.steps, workers=a.workers, seed=a.seed,
                                       oracle_state=oracle)
            print(_summary(a.out, finalize(a.out, cfg)))
            return 0
        cfg = load_data_config(a.config, episodes=a.episodes, steps=a.steps, workers=a.workers, seed=a.seed,
                               oracle_state=oracle)
        _check_launcher(a, cfg.workers)
        if a.overwrite:
            if a.part != (1, 1):
                raise ConfigError("--overwrite with --part would delete the other parts' shards: clear --out once, "
                                  "before the parts start")
            clear(a.out)
        manifest = generate(cfg, a.out, progress=not a.quiet, part=a.part, launcher=a.launcher,
                            ray_address=a.ray_address)
    except (ConfigError, FileNotFoundError, OutputError, LauncherError) as err:
        # OutputError: a full disk, a folder in use
        print(f"vtp data: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if (line := one_line_os_error(err)) is None:
            raise
        print(f"vtp data: {line}", file=sys.stderr)
        return 2
    except (SimulationError, IncompleteError) as err:
        print(f"vtp data: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        out = Path(a.out)
        kept = sum((out / PARTS / f"{p.name}.json").is_file() for p in out.glob("*.tar"))
        print(f"vtp data: interrupted; {kept} finished shards kept in {out}, rerun the same command to resume",
              file=sys.stderr)
        return 130
    if manifest is None:
        k, n = a.part
        print(f"vtp data: part {k}/{n} is written into {a.out}; other parts' shards are still missing: the last part "
              f"to finish writes dataset.json (or run `vtp data --finalize --out {a.out}` once they are all there)")
        return 0
    print(_summary(a.out, manifest))
    return 0


def preview(argv: list[str]) -> int:
    from vtp.core.files import OutputError
    from vtp.data.preview import write_preview

    p = ArgumentParser(prog="vtp data preview", description="PNG strip of one episode: frames, flow, force.")
    p.add_argument("--data", default="data/small", help="a `vtp data` output folder")
    p.add_argument("--out", default=None, help="PNG path (default: DATA/preview.png)")
    p.add_argument("--split", default="val")
    p.add_argument("--episode", type=integer(min=0), default=None, help="episode index (default: the split's first)")
    p.add_argument("--frames", type=integer(min=1), default=10)
    a = p.parse_args(argv)
    try:
        path = write_preview(a.data, a.out, split=a.split, episode=a.episode, frames=a.frames)
    except (OSError, ValueError, OutputError) as err:  # no folder, a damaged dataset.json, an unknown episode, full
        print(f"vtp data preview: {err}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


def verify(argv: list[str]) -> int:
    from vtp.data.integrity import verify

    p = ArgumentParser(
        prog="vtp data verify",
        description="Check every shard's sample count and sha256 against dataset.json. "
                    "Exit 0: all whole; 1: some shard is bad (rerun `vtp data` with the same arguments to replace it); "
                    "2: no such folder or no readable dataset.json.")
    p.add_argument("data", help="a `vtp data` output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        manifest, bad = verify(a.data, progress=not a.quiet)
    except (OSError, ValueError) as err:
        print(f"vtp data verify: {err}", file=sys.stderr)
        return 2
    total = sum(len(manifest["splits"][s]["shards"]) for s in manifest["splits"])
    checked = "sample count and sha256"
    for name, problem in bad:
        print(f"{name}: {problem}")
    if bad:
        print(f"vtp data verify: {len(bad)} of {total} shards of {a.data} are bad ({checked}); rerun `vtp data` "
              "with the same arguments to replace them")
        return 1
    print(f"vtp data verify: all {total} shards of {a.data} are whole ({checked})")
    return 0


def upgrade(argv: list[str]) -> int:
    from vtp.data.upgrade import upgrade

    p = ArgumentParser(
        prog="vtp data upgrade",
        description="Record in a dataset of an older vtp what this one's readers need: its layout (the simulated "
                    "finger's, which its keys show) and each shard's sha256 (vtp.data.upgrade). Only dataset.json "
                    "is rewritten. Exit 0: upgraded, or nothing to do; 2: not a dataset, or a damaged shard.")
    p.add_argument("data", help="a `vtp data` output folder")
    a = p.parse_args(argv)
    try:
        done = upgrade(a.data)
    except (OSError, ValueError) as err:
        print(f"vtp data upgrade: {err}", file=sys.stderr)
        return 2
    print(f"vtp data upgrade: {a.data}: recorded {' and '.join(done)}" if done else
          f"vtp data upgrade: {a.data} records its layout and shard sha256s already: nothing to do")
    return 0


def merge(argv: list[str]) -> int:
    from vtp.core.files import OutputError
    from vtp.data.merge import merge

    p = ArgumentParser(
        prog="vtp data merge",
        description="A dataset whose training split adds the episodes of `vtp control --record` folders to a "
                    "`vtp data` folder's (validation and test stay the base's; vtp.data.merge).")
    p.add_argument("base", help="a `vtp data` output folder")
    p.add_argument("recordings", nargs="+", help="`vtp control --record` folders")
    p.add_argument("--out", required=True, help="a new folder for the merged dataset")
    a = p.parse_args(argv)
    try:
        manifest = merge(a.out, a.base, a.recordings)
    except (ConfigError, OSError, ValueError, OutputError) as err:
        print(f"vtp data merge: {err}", file=sys.stderr)
        return 2
    added = sum(s["samples"] for s in manifest["sources"][1:])
    print(_summary(a.out, manifest) + f"; {added} recorded training samples")
    return 0


def floor(argv: list[str]) -> int:
    from vtp.data.integrity import ManifestError
    from vtp.evaluation.force_floor import (
        JITTERS_M,
        MAX_BRANCHES,
        ReplayError,
        floor_markdown,
        max_jitter,
        measure_floor,
        write_floor,
    )
    from vtp.evaluation.force_floor import __doc__ as about
    from vtp.sim.config import BoxConfig

    p = ArgumentParser(prog="vtp data floor", description=about.split("\n\n")[0],
                       epilog="Cost: (1 + branches x jitters) intervals per branched step; data/default's "
                              "test split with the defaults: 20 min of one core on a busy machine.")
    p.add_argument("--data", default="data/small", help="a `vtp data` output folder (default: %(default)s)")
    p.add_argument("--split", default="test")
    p.add_argument("--jitter", type=number(gt=0), nargs="+", default=list(JITTERS_M),
                   help="box offsets' std (m), each axis; at most the width of the scene's box placement ring "
                        f"(sim.boxes.radius: {max_jitter(BoxConfig()):g} m in the default scene)")
    p.add_argument("--branches",
                   type=integer(min=2, max=MAX_BRANCHES, why="each branch is an interval simulated again"),
                   default=4, help=f"branches per step and jitter (2 to {MAX_BRANCHES})")
    p.add_argument("--every", type=integer(min=1, max=MAX_STEPS, why="the most steps an episode of `vtp data` has"),
                   default=2, help=f"branch every N-th step of each episode (at most {MAX_STEPS})")
    p.add_argument("--episodes", type=integer(min=1, max=MAX_EPISODES, why="the most a `vtp data` run has"),
                   default=None, help=f"only the split's first N episodes (at most {MAX_EPISODES})")
    p.add_argument("--out", default=None, help="where floor.json, .md, .png go (default: DATA/floor)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        result = measure_floor(a.data, a.split, a.jitter, a.branches, a.every, a.episodes, progress=not a.quiet)
    except (OSError, ValueError, KeyError, ManifestError) as err:
        print(f"vtp data floor: error: {err}", file=sys.stderr)
        return 2
    except ReplayError as err:
        print(f"vtp data floor: error: {err}", file=sys.stderr)
        return 1
    paths = write_floor(result, a.out or Path(a.data) / "floor")
    print(floor_markdown(result))
    print(f"vtp data floor: -> {', '.join(map(str, paths))}")
    return 0
