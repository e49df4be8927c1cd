"""`vtp budget`: the error budget of the next force (vtp.evaluation.error_budget) on data written with
`vtp data --oracle_state`.

    vtp budget --data D [--reference N | --model TEST_METRICS_JSON] [--floor FLOOR_JSON] [--out DIR] [--rows ...]
"""

from __future__ import annotations

import argparse
import sys

from vtp.cli.args import ArgumentParser, integer


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of newtons, got '{text}'") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive RMSE in N, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from vtp.evaluation.error_budget import BOXES, MAX_ITER, ROW_NAMES

    p = ArgumentParser(
        prog="vtp budget",
        description="The next-force RMSE of learners given more and more of the simulator's state at t (box poses "
                    "and velocities, the joints' friction state, the contacts), history and capacity, against the "
                    "best vtp model and the floor: which of them holds the gap.",
        epilog="The data must hold the oracle files: `vtp data --config CONFIG --oracle_state --out D`. Each row is "
               "saved in OUT/rows/ as it finishes; run the same command again to resume.")
    p.add_argument("--data", required=True, help="a `vtp data --oracle_state` folder")
    p.add_argument("--out", help="where budget.json, budget.md and budget.png go (default: DATA/budget)")
    ref = p.add_mutually_exclusive_group()
    ref.add_argument("--reference", type=_positive, metavar="N",
                     help="the best vtp model's next-force RMSE (N) on the same test split")
    ref.add_argument("--model", metavar="TEST_METRICS_JSON",
                     help="read the reference from a `vtp test` test_metrics.json")
    p.add_argument("--floor", metavar="FLOOR_JSON",
                   help="a `vtp data floor` floor.json (default: DATA/floor/floor.json where there is one)")
    p.add_argument("--rows", nargs="+", choices=ROW_NAMES, metavar="ROW",
                   help=f"the rows to fit, of {', '.join(ROW_NAMES)} (default: all)")
    p.add_argument("--max_train", type=integer(min=2),
                   help="fit on at most this many training samples (random, seeded)")
    p.add_argument("--seed", type=integer(min=0), default=0, help="seed of the subsample, the MLPs and the GRU")
    p.add_argument("--boxes", type=integer(min=1), default=BOXES,
                   help="boxes whose state the box row gets, nearest the arm's azimuth first (default: %(default)s)")
    p.add_argument("--max_iter", type=integer(min=1), default=MAX_ITER,
                   help="the MLPs' epochs at most (default: the baselines' %(default)s)")
    p.add_argument("--gru_epochs", type=integer(min=1), default=MAX_ITER, help="the GRU's epochs at most")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from vtp.core.files import OutputError, output_folder
    from vtp.evaluation.error_budget import BUDGET_FIGURE, BUDGET_FILE, BUDGET_TABLE, run_budget

    try:
        if args.out:
            output_folder(args.out)
        result = run_budget(args.data, args.out, args.rows, args.reference, args.model, args.floor, args.seed,
                            args.max_train, args.boxes, args.max_iter, args.gru_epochs, progress=not args.quiet,
                            log=lambda s: print(s, flush=True))
    except (ValueError, FileNotFoundError, KeyError, OutputError) as err:  # BudgetError is a ValueError
        print(f"vtp budget: {err}", file=sys.stderr)
        return 2
    out = args.out or f"{args.data}/budget"
    print(f"vtp budget: {result['seconds']} s -> {out}/{BUDGET_FILE}, {out}/{BUDGET_TABLE}, {out}/{BUDGET_FIGURE}")
    if result.get("floor_missing"):
        print(f"vtp budget: {result['floor_missing']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
