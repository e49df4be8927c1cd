"""`vtp export`: a checkpoint's predictor as one ONNX or TorchScript file (vtp.inference.export), checked
against the Predictor at another batch size after writing."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vtp.cli.args import ArgumentParser


def build_parser() -> argparse.ArgumentParser:
    from vtp.inference.export import FORMATS
    from vtp.inference.export import __doc__ as about

    p = ArgumentParser(prog="vtp export", description=about.splitlines()[0])
    p.add_argument("--ckpt_path", required=True, type=Path, help="a checkpoint written by `vtp fit`")
    p.add_argument("--format", default="onnx", help=f"{' or '.join(FORMATS)} (default: onnx)")
    p.add_argument("--out", type=Path, default=None,
                   help="the file to write (default: beside the checkpoint, .onnx or .pt); never the checkpoint")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    return p


def _error(message: str, code: int = 2) -> int:
    print(f"vtp export: error: {message}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    from vtp.inference.export import CHECK_BATCH, FORMATS, PARITY_TOLERANCE, export, parity

    args = build_parser().parse_args(argv)
    if args.format not in FORMATS:
        return _error(f"--format must be {' or '.join(FORMATS)}, got {args.format!r}")
    from vtp.core.files import OutputError, refuse_existing, refuse_input
    from vtp.inference.predictor import Predictor
    from vtp.model.checkpoint import CheckpointError

    out = args.out or args.ckpt_path.with_suffix(FORMATS[args.format])
    try:  # before the checkpoint is read: an output never replaces an input, nor an existing file unasked
        refuse_input(out, [("the checkpoint", args.ckpt_path)])
        refuse_existing(out, args.overwrite)
        predictor = Predictor.from_checkpoint(args.ckpt_path)
        export(predictor, out, args.format, ckpt_path=args.ckpt_path)
    except (CheckpointError, OutputError) as err:
        return _error(str(err))
    except OSError as err:
        return _error(f"cannot write {out}: {err.strerror or err}")
    diff = parity(predictor, out, args.format)
    inputs = ", ".join(f"{s.name} {s.describe(batch=True)}" for s in predictor.specs)
    print(f"wrote {out} ({args.format}): inputs {inputs}; outputs {', '.join(predictor.outputs)}")
    worst = max(diff.values())
    print(f"largest difference from vtp.Predictor at batch {CHECK_BATCH}: {worst:.2g} (tolerance {PARITY_TOLERANCE:g})")
    if worst > PARITY_TOLERANCE:
        return _error(f"{out} differs from the Predictor by {worst:.3g} on "
                      f"{max(diff, key=diff.get)}, beyond {PARITY_TOLERANCE:g}", code=1)
    return 0
