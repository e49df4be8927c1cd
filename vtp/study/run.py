"""`vtp sweep`: create or continue a study and run its trials until the grid or n_trials is done.

The definition's format: ``vtp.study.definition`` (or sweeps/paper_grid.yaml).
"""

from __future__ import annotations

import argparse
import math
import shlex
import signal
import sys

import optuna
import yaml
from optuna.trial import TrialState

from vtp.core.args import ArgumentParser, integer
from vtp.study import definition
from vtp.study.definition import Sweep, SweepError, instantiate, load_sweep
from vtp.study.fit_check import check_fit_keys
from vtp.study.storage import StorageError, check_storage, fail_stale, fail_trials, open_storage, shown
from vtp.study.trial import fit_argv, make_objective

LIVE = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING, TrialState.FAIL)


def counted(trials) -> list:
    """Trials that hold a grid point or a place in n_trials: all but WAITING ones and skipped duplicates."""
    return [t for t in trials if t.state in LIVE and t.user_attrs.get("duplicate_of") is None]


def remaining(study: optuna.Study, sweep: Sweep) -> tuple[int, str]:
    """How many trials may still start (WAITING ones included), and why none when 0."""
    trials = study.get_trials(deepcopy=False)
    waiting = sum(t.state == TrialState.WAITING for t in trials)
    live = counted(trials)
    free = math.inf
    if sweep.is_grid:
        taken = {p for t in live if (p := sweep.point(t.params)) is not None}
        starting = sum(t.state == TrialState.RUNNING and sweep.point(t.params) is None for t in live)
        free = len(set(sweep.grid) - taken) - starting
    if sweep.n_trials is not None:
        free = min(free, sweep.n_trials - len(live))
    left = waiting + max(0, int(free) if free != math.inf else 0)
    if left > 0:
        return left, ""
    running = [t.number for t in live if t.state == TrialState.RUNNING]
    what = f"grid of {len(sweep.grid)} points" if sweep.is_grid else f"n_trials={sweep.n_trials}"
    why = f"{what} done or taken"
    if running:
        why += (f"; trial(s) {running} still RUNNING (another worker, or one a killed process left: it is retried"
                " once its heartbeat is older than the grace period; or rerun with --fail_running if no worker is alive)")
    return 0, why


def requeue(study: optuna.Study, sweep: Sweep, trials, why: str) -> list[int]:
    """Enqueue the params of ``trials`` again unless another trial did, does or will run them."""
    others = [t for t in study.get_trials(deepcopy=False)
              if t.state in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING, TrialState.WAITING)]
    covered = [t.system_attrs.get("fixed_params") or t.params for t in others]
    queued = []
    for t in trials:
        if not t.params or t.params in covered:
            continue
        study.enqueue_trial(t.params, user_attrs={"retry_of": t.number, "retry_reason": why})
        covered.append(t.params)
        queued.append(t.number)
    return queued


def progress_line(study: optuna.Study, sweep: Sweep, trial) -> str:
    seconds = (trial.datetime_complete - trial.datetime_start).total_seconds() if trial.datetime_complete else math.nan
    if trial.state == TrialState.PRUNED and trial.intermediate_values:
        step = max(trial.intermediate_values)
        result = f"pruned at epoch {step}, {sweep.monitor}={trial.intermediate_values[step]:.5g}"
    else:
        result = f"{', '.join(sweep.objectives)}=" + (", ".join(f"{v:.5g}" for v in trial.values) if trial.values else "-")
    params = " ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in trial.params.items())
    done = sum(t.state == TrialState.COMPLETE for t in study.get_trials(deepcopy=False))
    total = len(sweep.grid) if sweep.is_grid else sweep.n_trials
    note = trial.user_attrs.get("error") or ""
    note = f"  ({note.splitlines()[0][:160]})" if note else ""
    return (f"[{sweep.name}] trial {trial.number:4d} {trial.state.name:8s} {seconds:7.1f}s  "
            f"{result}  {params}  [{done}/{total} complete]{note}")


def run_sweep(sweep: Sweep, retry_failed: bool = False, fail_running: bool = False) -> dict:
    """Create or continue the study and run trials until the grid or n_trials is done; counts by state."""
    import torch

    threads = torch.get_num_threads()
    if sweep.torch_threads is not None:
        torch.set_num_threads(sweep.torch_threads)
    try:
        return _run_sweep(sweep, retry_failed, fail_running)
    finally:
        torch.set_num_threads(threads)


def _run_sweep(sweep: Sweep, retry_failed: bool, fail_running: bool) -> dict:
    # our own progress line per trial instead of Optuna's warnings, whose tracebacks (a Ctrl-C's too) run to
    # a hundred lines; a crashed trial keeps its traceback in the user attribute `traceback`
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    storage = open_storage(sweep.storage, sweep.heartbeat)  # first: a storage refused leaves no folder behind
    sweep.out.mkdir(parents=True, exist_ok=True)
    sampler = instantiate(sweep.sampler, search_space={k: s["choices"] for k, s in sweep.space.items()}
                          if sweep.is_grid else None)
    study = optuna.create_study(study_name=sweep.name, storage=storage, sampler=sampler,
                                pruner=instantiate(sweep.pruner), directions=sweep.directions, load_if_exists=True)
    study.set_user_attr("objectives", sweep.objectives)
    study.set_user_attr("fixed", {k: v if isinstance(v, (str, int, float, bool, type(None))) else str(v)
                                  for k, v in sweep.fixed.items()})
    study.set_user_attr("definition", str(sweep.source.resolve()) if sweep.source else None)
    print(f"[{sweep.name}] storage {shown(sweep.storage)}, folder {sweep.out}", flush=True)

    stuck: list[int] = []
    if fail_running:
        stuck = fail_trials(storage, study, study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)),
                            "failed by --fail_running (left RUNNING)")
        if stuck:
            print(f"[{sweep.name}] marked RUNNING trial(s) {stuck} FAILED (--fail_running)", flush=True)
    fail_stale(study)
    failed = [t for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,))
              if t.user_attrs.get("duplicate_of") is None
              and (retry_failed or t.number in stuck or t.user_attrs.get("interrupted"))]
    if queued := requeue(study, sweep, failed, "retry"):
        print(f"[{sweep.name}] running the points of trial(s) {queued} again", flush=True)

    mine: list[int] = []

    def after_trial(study: optuna.Study, trial) -> None:
        mine.append(trial.number)
        print(progress_line(study, sweep, trial), flush=True)
        fail_stale(study)
        if remaining(study, sweep)[0] == 0:
            study.stop()

    objective = make_objective(sweep)
    while True:
        left, why = remaining(study, sweep)
        if left == 0:
            print(f"[{sweep.name}] nothing left to run: {why}", flush=True)
            break
        n_before = len(study.get_trials(deepcopy=False))
        study.optimize(objective, catch=(Exception,), callbacks=[after_trial], gc_after_trial=True)
        if len(study.get_trials(deepcopy=False)) == n_before:  # nothing ran: do not spin
            break
    trials = study.get_trials(deepcopy=False)
    ran = [t for t in trials if t.number in mine]
    counts = {s.name: n for s in TrialState if (n := sum(t.state == s for t in trials))}
    by_state = {s.name: n for s in TrialState if (n := sum(t.state == s for t in ran))}
    print(f"[{sweep.name}] this worker ran {len(ran)} trial(s) {by_state}; the study holds {counts}", flush=True)
    return {"study": study, "ran": ran, "counts": counts}


# ----------------------------------------------------------------------------------------- the command


def _parse_set(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SweepError(f"--set takes KEY=VALUE (a dotted LightningCLI key), got {item!r}")
        try:
            out[key.removeprefix("--")] = yaml.safe_load(value) if value else value
        except yaml.YAMLError as err:  # a python tag too: plain YAML values only, never run
            raise SweepError(f"--set {item!r}: the value is not plain YAML ({getattr(err, 'problem', None) or err})") from None
    return out


def build_parser() -> argparse.ArgumentParser:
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
    args = build_parser().parse_args(argv)
    try:
        sweep = load_sweep(args.config, _parse_set(args.set), args.storage, args.out, args.n_trials)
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
    ok = [t for t in ran if t.state in (TrialState.COMPLETE, TrialState.PRUNED) or t.user_attrs.get("duplicate_of") is not None]
    return 1 if ran and not ok else 0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


if __name__ == "__main__":
    sys.exit(main())
