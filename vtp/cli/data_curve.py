"""`vtp data-curve`: test RMSE against the number of training samples (vtp.evaluation.data_curve), written as
data_curve.md, data_curve.json and data_curve.png into --out."""

from __future__ import annotations

import json
import sys

from vtp.cli.args import ArgumentParser


def main(argv: list[str] | None = None) -> int:
    from vtp.core.files import output_folder, write_text
    from vtp.data.integrity import ManifestError
    from vtp.evaluation.data_curve import CurveError, collect, curves, markdown, per_doubling, plot
    from vtp.evaluation.data_curve import __doc__ as about

    p = ArgumentParser(prog="vtp data-curve", description=about.split("\n\n")[0])
    p.add_argument("paths", nargs="+", help="`vtp fit` run folders (or folders above them), `vtp baselines` outputs")
    p.add_argument("--out", default="runs/data_curve",
                   help="folder for data_curve.md/.json/.png (default: %(default)s)")
    a = p.parse_args(argv)
    try:
        groups = curves(collect(a.paths))
    except (CurveError, ManifestError, FileNotFoundError, KeyError, json.JSONDecodeError) as err:
        print(f"vtp data-curve: error: {err}", file=sys.stderr)
        return 2
    slopes = per_doubling(groups)
    out = output_folder(a.out)
    write_text(out / "data_curve.json", json.dumps({"curves": groups, "per_doubling": slopes}, indent=1))
    table = markdown(groups, slopes)
    write_text(out / "data_curve.md", table)
    plot(groups, out / "data_curve.png")
    print(table)
    print(f"wrote {out}/data_curve.md, data_curve.json, data_curve.png")
    return 0
