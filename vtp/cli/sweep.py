"""`vtp sweep`: create or continue an Optuna study of fits and run its trials (vtp.study.run), or list a grid's
fit commands (--dry_run)."""

from __future__ import annotations

import argparse
import shlex
import signal
import sys

from vtp.cli.args import ArgumentParser, integer


def parse_set(items: list[str]) -> dict:
    """``--set KEY=VALUE`` items as overrides: each value read as plain YAML (never a python tag)."""
    import yaml

    from vtp.study.definition import SweepError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SweepError(f"--set takes KEY=VALUE (a dotted LightningCLI key), got {item!r}")
        try:
            out[key.removeprefix("--")] = yaml.safe_load(value) if value else value
        except yaml.YAMLError as err:  # a python tag too: plain YAML values only, never run
            why = getattr(err, "problem", None) or err
            raise SweepError(f"--set {item!r}: the value is not plain YAML ({why})") from None
    return out


def build_parser() -> argparse.ArgumentParser:
    from vtp.study import definition

    p = ArgumentParser(prog="vtp sweep", description=definition.__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="Definition format: see `python -c 'import vtp.study.definition as d; help(d)'` "
                              "or sweeps/paper_grid.yaml.")
    p.add_argument("--config", required=True, help="the sweep definition (sweeps/*.yaml)")
    p.add_argument("--n_trials", type=integer(min=1), help="the study's total number of trials (all workers together)")
    p.add_argument("--storage", help="RDB URL, .db path, journal:PATH or PATH.log (default sqlite:///<out>/<name>.db)")
    p.add_argument("--out", help="the sweep's folder (default: the definition's `out`, or sweeps_out/<name>)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a fixed LightningCLI override, e.g. --set data.init_args.root=data/large (repeatable)")
    p.add_argument("--retry_failed", action="store_true", help="run the points of FAILED trials again")
    p.add_argument("--fail_running", action="store_true",
                   help="mark RUNNING trials FAILED and run them again: only when no other worker is alive")
    p.add_argument("--dry_run", action="store_true", help="print the trials' fit commands (grid) and exit")
    return p


def main(argv: list[str] | None = None) -> int:
    from optuna.trial import TrialState

    from vtp.study.definition import SweepError, load_sweep
    from vtp.study.fit_check import check_fit_keys
    from vtp.study.run import run_sweep
    from vtp.study.storage import StorageError, check_storage, shown
    from vtp.study.trial import fit_argv

    args = build_parser().parse_args(argv)
    try:
        sweep = load_sweep(args.config, parse_set(args.set), args.storage, args.out, args.n_trials)
        check_storage(sweep.storage)
        check_fit_keys(sweep)  # a key `vtp fit` refuses would fail every trial
    except (SweepError, StorageError) as err:
        print(f"vtp sweep: error: {err}", file=sys.stderr)
        return 2
    if args.dry_run:
        points = sweep.grid or []
        for point in points:
            print("vtp " + shlex.join(fit_argv(sweep, dict(zip(sweep.space, point)), sweep.out / "trial_NNNN")))
        print(f"# {len(points)} grid point(s), run in the sampler's order (NNNN: the trial number); storage "
              f"{shown(sweep.storage)}" if points else "# not a grid: nothing to list")
        return 0
    previous = signal.signal(signal.SIGTERM, _raise_interrupt), signal.getsignal(signal.SIGINT)
    try:
        result = run_sweep(sweep, retry_failed=args.retry_failed, fail_running=args.fail_running)
    except StorageError as err:  # checked and connected once, before any trial
        print(f"vtp sweep: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n[{sweep.name}] interrupted: the trial in progress is FAILED (interrupted) and runs again when "
              "you rerun the same command", file=sys.stderr)
        return 130
    finally:  # Lightning ignores SIGINT after a Ctrl-C in fit: give the caller its handlers back
        signal.signal(signal.SIGTERM, previous[0])
        signal.signal(signal.SIGINT, previous[1])
    ran = result["ran"]
    ok = [t for t in ran
          if t.state in (TrialState.COMPLETE, TrialState.PRUNED) or t.user_attrs.get("duplicate_of") is not None]
    return 1 if ran and not ok else 0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")
