"""`vtp compare`: finished runs side by side (vtp.evaluation.run_comparison), printed and, with --out, written
as compare.md and compare.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from vtp.cli.args import ArgumentParser


def main(argv: list[str] | None = None) -> int:
    import yaml

    from vtp.core.files import output_folder, write_text
    from vtp.evaluation.run_comparison import __doc__ as about
    from vtp.evaluation.run_comparison import by_seed, describe, seed_table, table

    p = ArgumentParser(prog="vtp compare", description=about.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="run folders (runs/NAME/version_N)")
    p.add_argument("--seeds", action="store_true", help="one row per setting: mean ± std over the runs that differ "
                   "only in seed_everything")
    p.add_argument("--out", help="write compare.md and compare.json into this folder too")
    args = p.parse_args(argv)
    try:
        rows = [describe(Path(r)) for r in args.runs]
    except (FileNotFoundError, yaml.YAMLError) as err:
        print(f"vtp compare: {err}", file=sys.stderr)
        return 2
    if args.seeds:
        rows = by_seed(rows)
    text = seed_table(rows) if args.seeds else table(rows)
    print(text)
    if args.out:
        out = output_folder(args.out)
        write_text(out / "compare.md", text + "\n")
        write_text(out / "compare.json", json.dumps(rows, indent=1, default=str))
        print(f"vtp compare: -> {out / 'compare.md'}, {out / 'compare.json'}")
    return 0
