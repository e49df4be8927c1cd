"""`vtp sweep`: create or continue a study and run its trials until the grid or n_trials is done.

The definition's format: ``vtp.study.definition`` (or sweeps/paper_grid.yaml).
"""

from __future__ import annotations

import math

import optuna
from optuna.trial import TrialState

from vtp.study.definition import Sweep, instantiate
from vtp.study.storage import fail_stale, fail_trials, open_storage, shown
from vtp.study.trial import make_objective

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
                " once its heartbeat is older than the grace period; or rerun with --fail_running "
                "if no worker is alive)")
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
        values = ", ".join(f"{v:.5g}" for v in trial.values) if trial.values else "-"
        result = f"{', '.join(sweep.objectives)}=" + values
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
