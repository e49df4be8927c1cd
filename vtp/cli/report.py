"""`vtp report`: the paper's Fig. 8A and Table 1 from a `vtp sweep` study (vtp.study.report), into --out or
report/ beside the study's .db."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vtp.cli.args import ArgumentParser


def build_parser() -> argparse.ArgumentParser:
    from vtp.study.report import __doc__ as about

    p = ArgumentParser(prog="vtp report", description=about.split("\n\n")[0])
    p.add_argument("--study", help="the study's .db (or journal .log) path, or its name (with --storage)")
    p.add_argument("--storage", help="storage URL (sqlite:///..., postgresql://..., journal:PATH)")
    p.add_argument("--out", help="output folder (default: report/ beside the .db, else sweeps_out/<study>/report)")
    p.add_argument("--spread", choices=("std", "minmax"), default="std", help="spread over seeds in the figure")
    return p


def main(argv: list[str] | None = None) -> int:
    from vtp.study.report import write_report
    from vtp.study.storage import resolve_study

    args = build_parser().parse_args(argv)
    try:
        storage, name = resolve_study(args.study, args.storage)
        if args.out:
            out = Path(args.out)
        elif storage.startswith("sqlite:///"):
            out = Path(storage.removeprefix("sqlite:///")).parent / "report"
        else:
            out = Path("sweeps_out") / name / "report"
        result = write_report(storage, name, out, args.spread)
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"vtp report: error: {err}", file=sys.stderr)
        return 2
    print(f"vtp report: {len(result['rows'])} COMPLETE trial(s) of {name!r} -> {result['paths']['report_md']}")
    return 0
