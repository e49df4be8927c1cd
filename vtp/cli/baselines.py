"""`vtp baselines`: fit the baselines of a dataset (vtp.evaluation.baselines) and write baselines.json and
baselines.md into its folder (or --out)."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

from vtp.cli.args import ArgumentParser, integer


def build_parser() -> argparse.ArgumentParser:
    from vtp.evaluation.baselines import BOXES
    from vtp.evaluation.baselines import __doc__ as about

    p = ArgumentParser(prog="vtp baselines", description=about.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a `vtp data` output folder (holds dataset.json)")
    p.add_argument("--out", help="where baselines.json and baselines.md go (default: the data folder)")
    p.add_argument("--max_train", type=integer(min=2),
                   help="fit on at most this many training samples (random, seeded)")
    p.add_argument("--train_shards", type=integer(min=1),
                   help="fit on the first N training shards only (whole episodes, as `vtp fit`'s data.train_shards)")
    p.add_argument("--mirror", action="store_true",
                   help="fit on the training samples and their mirror images (vtp.data.mirror), "
                        "as `vtp fit`'s model.mirror")
    p.add_argument("--seed", type=integer(min=0), default=0,
                   help="seed of the subsample and of the MLPs and classifiers")
    p.add_argument("--boxes", type=integer(min=0), default=BOXES,
                   help="boxes whose state the privileged baselines get, nearest the arm's azimuth first")
    p.add_argument("--rollout_steps", type=integer(min=1), nargs="*", default=[1, 2, 4, 8], metavar="K",
                   help="roll the MLPs out over K steps (vtp.evaluation.baseline_rollouts); none given: no rollouts")
    return p


def main(argv: list[str] | None = None) -> int:
    from vtp.core.filenames import BASELINES_TABLE
    from vtp.core.files import OutputError, output_folder, write_text
    from vtp.data.datamodule import ShardDataModule
    from vtp.evaluation.against_baselines import BASELINES_FILE
    from vtp.evaluation.baseline_rollouts import add_rollouts, rollout_baselines
    from vtp.evaluation.baseline_rollouts import markdown as rollout_markdown
    from vtp.evaluation.baselines import fit_baselines, json_safe, markdown

    args = build_parser().parse_args(argv)
    out = Path(args.out) if args.out else Path(args.data)
    try:
        if args.out:  # before the fits: a file there, or no way to create the folder, is one line now
            output_folder(out)
        dm = ShardDataModule(args.data, num_workers=0, train_shards=args.train_shards)
        log = functools.partial(print, flush=True)
        result = fit_baselines(dm, args.max_train, args.seed, args.boxes, log=log, mirror=args.mirror)
        if args.rollout_steps:  # the MLPs rolled out over k steps, beside their one-step rows
            add_rollouts(result, rollout_baselines(dm, args.max_train, args.seed, args.mirror, args.rollout_steps, log))
        result = json_safe(result)
    except (ValueError, FileNotFoundError, KeyError, OutputError) as err:
        print(f"vtp baselines: {err}", file=sys.stderr)
        return 2
    try:  # each file whole or not at all; a full disk is one line
        write_text(out / BASELINES_FILE, json.dumps(result, indent=1))
        write_text(out / BASELINES_TABLE, markdown(result) + rollout_markdown(result))
    except OutputError as err:
        print(f"vtp baselines: {err}", file=sys.stderr)
        return 2
    print(f"vtp baselines: {result['seconds']} s -> {out / BASELINES_FILE}, {out / BASELINES_TABLE}")
    return 0
