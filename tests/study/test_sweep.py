"""`vtp sweep` and `vtp report`: real studies of tiny models on tiny shards, several workers, crashes, kills.

The test definitions are tests/conf/sweep_*.yaml (config paths relative to that folder); the data root
comes in with `--set data.init_args.root=...`. The tests that start worker processes (two workers on one
grid, killed workers) are marked slow; `vtp sweep` and `vtp report` also run in-process by default.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from vtp.cli import main
from vtp.core.cases import case_name
from vtp.study.definition import SweepError, instantiate, load_sweep
from vtp.study.findings import PAPER_TABLE1, findings
from vtp.study.report import table1
from vtp.study.storage import open_storage
from vtp.study.summary import summarize
from vtp.study.trial import cli_value, fit_argv

from conftest import CONF, REPO


def sweep_args(name: str, data: Path, out: Path, *extra: str) -> list[str]:
    return ["sweep", "--config", str(CONF / f"sweep_{name}.yaml"), "--out", str(out),
            "--set", f"data.init_args.root={data}", *extra]


def load(out: Path, name: str, storage: str | None = None) -> optuna.Study:
    return optuna.load_study(study_name=name, storage=open_storage(storage or f"sqlite:///{out / name}.db"))


def by_state(study: optuna.Study) -> dict[str, int]:
    return {s.name: n for s in TrialState if (n := sum(t.state == s for t in study.trials))}


def worker(args: list[str], cwd: Path, log: Path) -> subprocess.Popen:
    """`python -m vtp.cli ARGS` in its own process, output to ``log``."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "vtp.cli", *args], cwd=cwd, env=env,
                            stdout=log.open("w"), stderr=subprocess.STDOUT)


def wait_for_running(out: Path, name: str, storage: str, proc: subprocess.Popen, timeout: float = 120) -> None:
    """Until the worker's trial is RUNNING with its run folder written (its fit has started)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the worker ended before its trial started"
        try:
            trials = load(out, name, storage).get_trials(states=(TrialState.RUNNING,))
        except Exception:  # the study or its tables are not written yet
            trials = []
        if trials and (Path(trials[0].user_attrs.get("run_dir", "/nonexistent")) / "hparams.yaml").exists():
            return
        time.sleep(0.5)
    raise AssertionError("no RUNNING trial appeared")


# ----------------------------------------------------------------------------------------- definitions


@pytest.mark.parametrize("name, points, sampler", [
    ("paper_grid", 27, optuna.samplers.GridSampler),
    ("paper_grid_small", 27, optuna.samplers.GridSampler),
    ("tune", None, optuna.samplers.TPESampler),
])
def test_shipped_definitions_load_and_instantiate(name, points, sampler):
    sw = load_sweep(REPO / "sweeps" / f"{name}.yaml")
    assert sw.name == name and isinstance(instantiate(sw.sampler, search_space={
        k: s.get("choices") for k, s in sw.space.items()}), sampler)
    if points is not None:
        assert len(sw.grid) == points
    if sw.is_grid:  # the paper's cases, each mapped to its base config
        assert sw.space["modality"]["choices"] == ["proprio", "vision_prop", "vision_prop_flow"]
        assert sorted({v for s in sw.space.values() for v in s["choices"]} & {16, 64, 128}) == [16, 64, 128]
        for case in sw.space["modality"]["choices"]:
            assert sw.modalities[case]["configs"] == [(REPO / "configs" / f"{case}.yaml").resolve()]
        assert sw.pruner is None
    else:
        assert isinstance(instantiate(sw.pruner), optuna.pruners.MedianPruner) and sw.monitor == "val/loss"
    assert sw.storage == f"sqlite:///{sw.out / name}.db"


@pytest.mark.parametrize("name", ["paper_scale", "paper_grid_small"])
def test_the_dry_run_lists_the_points_in_the_order_the_trials_get_them(name, capsys):
    """GridSampler shuffles its grid: trial n gets grid[n], which `vtp sweep --dry_run` prints in turn."""
    sw = load_sweep(REPO / "sweeps" / f"{name}.yaml")
    space = {k: s["choices"] for k, s in sw.space.items()}
    study = optuna.create_study(sampler=instantiate(sw.sampler, search_space=space))
    order, in_file_order = sw.grid, list(itertools.product(*space.values()))
    assert sorted(order, key=str) == sorted(in_file_order, key=str) and order != in_file_order
    seen = []
    study.optimize(lambda trial: seen.append(tuple(trial.suggest_categorical(k, v) for k, v in space.items())) or 0.0)
    assert seen == order  # the sampler stops the study once its grid is done
    assert main(["sweep", "--config", str(REPO / "sweeps" / f"{name}.yaml"), "--dry_run"]) == 0
    lines = capsys.readouterr().out.splitlines()[:-1]
    seeded = [f"--seed_everything {point[-1]}" in line for line, point in zip(lines, order, strict=True)]
    assert seeded == [True] * len(order)


def test_fit_arguments_and_values():
    sw = load_sweep(CONF / "sweep_pair.yaml", {"data.init_args.root": "/d"}, out="/tmp/s")
    argv = fit_argv(sw, {"modality": "vision_prop", "model.init_args.network.latent_dim": 4}, Path("/tmp/s/trial_0003"))
    text = " ".join(argv)
    assert argv[:3] == ["fit", "--config", str((CONF / "vision_prop.yaml").resolve())]
    assert "--data.init_args.root /d" in text and "--model.init_args.network.latent_dim 4" in text
    assert "--trainer.logger.init_args.save_dir /tmp/s --trainer.logger.init_args.name null" in text
    assert "--trainer.logger.init_args.version trial_0003 --checkpoint.dirpath /tmp/s/trial_0003/checkpoints" in text
    assert argv[-2:] == ["--test_after_fit", "true"]
    assert [cli_value(v) for v in (1e-05, 0.001, 3, True, None, ["vision", "proprio"], "x")] == [
        "1.0e-05", "0.001", "3", "true", "null", '["vision", "proprio"]', "x"]
    assert case_name(["proprio", "vision"], ["flow", "proprio", "force"]) == "vision_prop_flow"


@pytest.mark.parametrize("patch, message", [
    ({"surprise": 1}, "unknown keys"),
    ({"space": {"modality": [["vision", "proprio"]]}}, "choices must be str"),
    ({"space": {"modality": ["vision_only"]}}, "not defined under `modalities`"),
    ({"space": {"model.init_args.lr": {"type": "float", "low": 1e-4}}}, "needs `low` and `high`"),
    ({"study": {"name": "x", "directions": ["minimize", "minimize"], "objectives": ["a", "b"],
                "pruner": {"class_path": "optuna.pruners.MedianPruner"}}}, "single-objective"),
    ({"study": {"name": "x", "sampler": {"class_path": "optuna.samplers.NoSuchSampler"}}}, "cannot import"),
    ({"study": {"name": "x", "sampler": {"class_path": "optuna.samplers.TPESampler"}}}, "give `n_trials`"),
    ({"fixed": {"model.init_args.network.latent_dim": 3}}, "both fixed and searched"),
    # a definition cannot name an arbitrary callable: it would run when the sweep starts
    ({"study": {"name": "x", "sampler": {"class_path": "subprocess.run", "init_args": {"args": "touch pwned"}}}},
     "may name only subclasses of optuna.samplers.BaseSampler"),
    ({"study": {"name": "x", "sampler": {"class_path": "optuna.pruners.MedianPruner"}}}, "not a subclass"),
    ({"study": {"name": "x", "sampler": {"class_path": "optuna.samplers.GridSampler"},
                "pruner": {"class_path": "os.system"}}}, "subclasses of optuna.pruners.BasePruner"),
])
def test_bad_definitions_say_what_is_wrong(patch, message):
    raw = {"study": {"name": "x", "sampler": {"class_path": "optuna.samplers.GridSampler"}},
           "modalities": {"proprio": str(CONF / "proprio.yaml")},
           "space": {"modality": ["proprio"], "model.init_args.network.latent_dim": [4, 8]}}
    with pytest.raises(SweepError, match=message):
        load_sweep({**raw, **patch})


def test_storages(tmp_path):
    assert isinstance(open_storage(f"journal:{tmp_path / 'a.log'}"), optuna.storages.JournalStorage)
    assert isinstance(open_storage(str(tmp_path / "b.log")), optuna.storages.JournalStorage)
    rdb = open_storage(str(tmp_path / "c.db"), {"interval": 5, "grace_period": 10, "max_retry": 1})
    assert isinstance(rdb, optuna.storages.RDBStorage) and rdb.get_heartbeat_interval() == 5


# ----------------------------------------------------------------------------------------- real studies


def test_grid_study_records_results_and_resumes_without_redoing(tiny_data, tmp_path, capsys):
    out = tmp_path / "grid"
    assert main(sweep_args("grid", tiny_data, out)) == 0
    assert "trial    0 COMPLETE" in capsys.readouterr().out  # the progress line
    study = load(out, "grid")
    assert by_state(study) == {"COMPLETE": 2}
    assert sorted(t.params["model.init_args.network.latent_dim"] for t in study.trials) == [4, 8]
    for t in study.trials:
        a = t.user_attrs
        assert a["modality"] == "proprio" and a["latent_dim"] == t.params["model.init_args.network.latent_dim"]
        for key in ("test/rmse_proprio", "test/rmse_force", "test/baseline_rmse_proprio", "test/baseline_rmse_force"):
            assert math.isfinite(a[key]) and a[key] > 0
        assert t.value == a["test/rmse_force"]
        assert {"mi_encoded", "mi_conditioned", "mi_gain_percent"} <= set(a) and a["mi_n_samples"] == 12
        assert math.isfinite(a["mi_encoded"]) and math.isfinite(a["mi_conditioned"])
        run = Path(a["run_dir"])
        assert run == out / f"trial_{t.number:04d}" and (run / "config.yaml").is_file()
        assert list(run.glob("events.out.tfevents.*")) and Path(a["checkpoint"]).is_file()
        assert Path(a["checkpoint"]).parent == run / "checkpoints" and a["duration_s"] > 0
    # started again: the grid is exhausted, nothing is redone
    assert main(sweep_args("grid", tiny_data, out)) == 0
    assert "nothing left to run" in capsys.readouterr().out
    assert len(load(out, "grid").trials) == 2


def test_pruned_trial_is_recorded_pruned(tiny_data, tmp_path):
    out = tmp_path / "prune"
    assert main(sweep_args("prune", tiny_data, out)) == 0
    (trial,) = load(out, "prune").trials
    assert trial.state == TrialState.PRUNED and trial.intermediate_values  # val/loss reported at epoch 0
    assert "pruned" in trial.user_attrs["pruned"]
    assert not (Path(trial.user_attrs["run_dir"]) / "test_metrics.json").exists()


def test_crashing_trial_is_failed_and_the_sweep_goes_on(tiny_data, tmp_path, capsys):
    out = tmp_path / "crash"
    assert main(sweep_args("crash", tiny_data, out)) == 0
    study = load(out, "crash")
    assert by_state(study) == {"COMPLETE": 1, "FAIL": 1}
    (failed,) = [t for t in study.trials if t.state == TrialState.FAIL]
    assert failed.params["model.init_args.lr"] == 1e12 and "FloatingPointError" in failed.user_attrs["error"]
    assert "non-finite loss" in failed.user_attrs["error"] and "FAIL" in capsys.readouterr().out
    # a plain restart leaves the crashed point alone; --retry_failed runs it again (it crashes again)
    assert main(sweep_args("crash", tiny_data, out)) == 0 and len(load(out, "crash").trials) == 2
    assert main(sweep_args("crash", tiny_data, out, "--retry_failed")) == 1  # every trial it ran failed
    study = load(out, "crash")
    assert by_state(study) == {"COMPLETE": 1, "FAIL": 2}
    assert study.trials[-1].user_attrs["retry_of"] == failed.number


@pytest.fixture(scope="module")
def pair_study(tiny_data, tmp_path_factory):
    """Two `vtp sweep` processes filling one 4-point grid in one SQLite study (slow: two processes)."""
    out = tmp_path_factory.mktemp("pair")
    logs = [out.parent / f"{out.name}_worker{i}.log" for i in range(2)]
    procs = [worker(sweep_args("pair", tiny_data, out), out.parent, log) for log in logs]
    for proc, log in zip(procs, logs):
        assert proc.wait(timeout=600) == 0, log.read_text()[-3000:]
    return out, [log.read_text() for log in logs]


@pytest.fixture(scope="module")
def grid_study(tiny_data, tmp_path_factory):
    """The same 4-point grid, filled by one in-process `vtp sweep`."""
    out = tmp_path_factory.mktemp("grid4")
    assert main(sweep_args("pair", tiny_data, out)) == 0
    return out


@pytest.mark.slow
def test_two_workers_fill_one_grid_exactly_once(pair_study):
    out, logs = pair_study
    study = load(out, "pair")
    complete = study.get_trials(states=(TrialState.COMPLETE,))
    points = [(t.params["modality"], t.params["model.init_args.network.latent_dim"]) for t in complete]
    assert len(points) == len(set(points)) == 4 and len(study.trials) == 4
    assert set(points) == {(m, d) for m in ("proprio", "vision_prop") for d in (4, 8)}
    assert all(len(t.values) == 2 for t in complete)  # two objectives: proprio and force RMSE
    ran = [sum(f"trial {t.number:4d} COMPLETE" in log for t in complete) for log in logs]
    assert all(n >= 1 for n in ran) and sum(ran) == 4, logs  # both workers took part


def test_report_has_fig8a_table1_and_the_papers_numbers(grid_study, tmp_path):
    out = grid_study
    dest = tmp_path / "report"
    assert main(["report", "--study", str(out / "pair.db"), "--out", str(dest)]) == 0
    for name in ("fig8a.png", "table1.md", "table1.csv", "rmse.csv", "rmse.json", "trials.csv", "report.md"):
        assert (dest / name).is_file() and (dest / name).stat().st_size > 0, name
    rows = list(csv.reader((dest / "table1.csv").open()))
    assert rows[0] == ["case", "latent_space", "4", "8"]
    assert [r[:2] for r in rows[1:]] == [[c, s] for c in ("proprio", "vision_prop")
                                          for s in ("encoded_mi", "conditioned_gain_percent")]
    assert all(math.isfinite(float(v)) for r in rows[1:] if r[1] == "encoded_mi" for v in r[2:])
    md = (dest / "table1.md").read_text().splitlines()
    assert md[0] == "| input modalities | latent space | 4 | 8 |" and len(md) == 2 + 4
    cells = json.loads((dest / "rmse.json").read_text())["cells"]
    assert len(cells) == 4 and all(math.isfinite(c[k]) for c in cells for k in
                                   ("rmse_proprio_mean", "rmse_force_mean", "baseline_rmse_force_mean"))
    text = (dest / "report.md").read_text()
    for needle in ("| 4 | 8 | 16 | 64 | 128 |", "– (0.32)", "– (+650%)", "fig8a.png", "optuna-dashboard",
                   "tensorboard --logdir", "vision slightly improves", "Vision enables a finer force estimation",
                   "pip install '.[dashboard]'"):
        assert needle in text, needle
    # the same study through --storage URL and a study name
    argv = ["report", "--study", "pair", "--storage", f"sqlite:///{out / 'pair.db'}", "--out", str(tmp_path / "r2")]
    assert main(argv) == 0


def test_findings_on_paper_like_numbers():
    rows, n = [], 0
    paper = PAPER_TABLE1
    for case, force in (("proprio", (0.40, 0.39, 0.38)), ("vision_prop", (0.30, 0.25, 0.20)),
                        ("vision_prop_flow", (0.31, 0.26, 0.21))):
        for i, latent in enumerate((16, 64, 128)):
            for seed in range(3):
                enc = paper[case]["encoded"][i]
                rows.append({"trial": n, "case": case, "latent_dim": latent, "seed": seed,
                             "run_dir": "", "checkpoint": "",
                             "test/rmse_proprio": (0.10 if case == "proprio" else 0.09) + 0.001 * seed,
                             "test/rmse_force": force[i] + 0.01 * seed * (i + 1),
                             "test/baseline_rmse_proprio": 0.2, "test/baseline_rmse_force": 0.5,
                             "test/rmse_flow": None, "test/baseline_rmse_flow": None,
                             "mi_encoded": enc, "mi_conditioned": enc * (1 + paper[case]["gain"][i] / 100),
                             "mi_gain_percent": None})
                n += 1
    summary = summarize(rows)
    figure, table = findings(summary)
    assert len(figure) == 2 + 2 + 1 + 2 and all(". Reproduced:" in s for s in figure), figure
    assert len(table) == 1 + 2 * 2 and all(". Reproduced:" in s for s in table), table
    md, csv_rows = table1(summary, with_paper=True)
    assert "0.320 ± 0.000 (0.32)" in md and "+650% (+650%)" in md and len(csv_rows) == 1 + 6


def test_findings_count_only_differences_beyond_the_seed_spread():
    rows = []
    for case, force_mean in (("proprio", 0.300), ("vision_prop", 0.295)):  # 0.005 apart, seeds spread by 0.02
        for latent in (16, 128):
            for seed in range(3):
                force = force_mean + 0.02 * (seed - 1)
                rows.append({"trial": len(rows), "case": case, "latent_dim": latent, "seed": seed, "run_dir": "",
                             "checkpoint": "", "test/rmse_proprio": 0.1, "test/rmse_force": force,
                             "test/baseline_rmse_proprio": 0.2, "test/baseline_rmse_force": 0.5,
                             "test/rmse_flow": None, "test/baseline_rmse_flow": None,
                             "mi_encoded": 0.2 + 0.05 * (seed - 1) - 0.001 * (latent == 128), "mi_conditioned": 0.25,
                             "mi_gain_percent": None})
    figure, table = findings(summarize(rows))
    force_claim = next(s for s in figure if s.startswith("**Vision enables a finer force"))
    assert "Not reproduced" in force_claim and "2 of 2 differences lie within the seed spread" in force_claim
    assert all("Reproduced:" not in s for s in figure + table if "larger latent" in s or "encoded space" in s)
    assert any("does not fall beyond the seed spread" in s for s in table)


# ----------------------------------------------------------------------------------------- killed workers


@pytest.mark.slow
@pytest.mark.parametrize("storage, stop", [
    ("sqlite", signal.SIGKILL),  # left RUNNING: its heartbeat goes stale, the next worker fails and retries it
    ("journal", signal.SIGTERM),  # stopped: FAILED as interrupted, run again on restart
])
def test_a_killed_worker_does_not_block_the_grid(tiny_data, tmp_path, storage, stop):
    out = tmp_path / "kill"
    url = f"journal:{out / 'kill.log'}" if storage == "journal" else f"sqlite:///{out / 'kill.db'}"
    proc = worker(sweep_args("kill", tiny_data, out, "--storage", url, "--set", "trainer.max_epochs=200"),
                  tmp_path, tmp_path / "worker.log")
    try:
        wait_for_running(out, "kill", url, proc)
        proc.send_signal(stop)
        assert proc.wait(timeout=60) == (-signal.SIGKILL if stop == signal.SIGKILL else 130)
    finally:
        if proc.poll() is None:
            proc.kill()
    (left,) = load(out, "kill", url).trials
    if stop == signal.SIGKILL:
        assert left.state == TrialState.RUNNING
        time.sleep(3)  # past the definition's 2 s grace period
    else:
        assert left.state == TrialState.FAIL and left.user_attrs["interrupted"]
    assert main(sweep_args("kill", tiny_data, out, "--storage", url)) == 0
    study = load(out, "kill", url)
    assert [t.state for t in study.trials] == [TrialState.FAIL, TrialState.COMPLETE]
    assert study.trials[1].params == left.params


def test_fail_running_frees_a_point_without_heartbeat(tiny_data, tmp_path):
    """Journal storage has no heartbeat: a trial left RUNNING waits for --fail_running."""
    out, url = tmp_path / "kill", f"journal:{tmp_path / 'kill' / 'kill.log'}"
    study = optuna.create_study(study_name="kill", storage=open_storage(url),
                                sampler=optuna.samplers.GridSampler({"model.init_args.network.latent_dim": [4]}))
    study.ask().suggest_categorical("model.init_args.network.latent_dim", [4])  # a worker that died mid-trial
    assert main(sweep_args("kill", tiny_data, out, "--storage", url)) == 0  # nothing to do: the point is taken
    assert [t.state for t in load(out, "kill", url).trials] == [TrialState.RUNNING]
    assert main(sweep_args("kill", tiny_data, out, "--storage", url, "--fail_running")) == 0
    study = load(out, "kill", url)
    assert [t.state for t in study.trials] == [TrialState.FAIL, TrialState.COMPLETE]
    assert "fail_running" in study.trials[0].user_attrs["error"]


# ----------------------------------------------------------------------------------------- a PostgreSQL server


def test_a_study_on_postgresql_records_and_reports(postgres_url, tiny_data, tmp_path):
    """The storage URL a cluster's workers set: one in-process worker fills the grid, `vtp report` reads it."""
    out = tmp_path / "pg"
    assert main(sweep_args("grid", tiny_data, out, "--storage", postgres_url)) == 0
    study = load(out, "grid", postgres_url)
    assert by_state(study) == {"COMPLETE": 2}
    assert isinstance(open_storage(postgres_url), optuna.storages.RDBStorage)
    assert main(["report", "--study", "grid", "--storage", postgres_url, "--out", str(tmp_path / "report")]) == 0
    assert (tmp_path / "report" / "table1.md").is_file()


# in the default run although it starts two processes: it is the check that a multi-machine sweep survives a
# lost worker, and CI must run it on a real server
def test_two_workers_on_postgresql_one_killed_every_point_completes_once(postgres_url, tiny_data, tmp_path):
    """Two `vtp sweep` processes share one study on a real PostgreSQL server. Worker A, whose trials are long
    (200 epochs), is SIGKILLed mid-trial and leaves it RUNNING; worker B fails it once its heartbeat is older
    than the grace period (2 s; it checks after each of its trials), and runs its point again from the retry
    Optuna's RetryHeartbeatStaleTrialCallback enqueued. Every grid point completes exactly once."""
    out = tmp_path / "shared"
    args = sweep_args("postgres", tiny_data, out, "--storage", postgres_url)
    a = worker([*args, "--set", "trainer.max_epochs=200"], tmp_path, tmp_path / "a.log")
    b = None
    try:
        wait_for_running(out, "shared", postgres_url, a)
        b = worker(args, tmp_path, tmp_path / "b.log")
        a.send_signal(signal.SIGKILL)
        assert a.wait(timeout=60) == -signal.SIGKILL
        assert b.wait(timeout=240) == 0, (tmp_path / "b.log").read_text()[-3000:]
    finally:
        for proc in (a, b):
            if proc is not None and proc.poll() is None:
                proc.kill()
    study = load(out, "shared", postgres_url)
    (killed,) = [t for t in study.trials if t.state == TrialState.FAIL]
    complete = study.get_trials(states=(TrialState.COMPLETE,))
    points = sorted(t.params["model.init_args.network.latent_dim"] for t in complete)
    assert points == [4, 6, 8] and len(study.trials) == 4, by_state(study)  # each once; none lost, none twice
    (retry,) = [t for t in complete if t.params == killed.params]
    assert retry.number > killed.number and killed.user_attrs.get("run_dir")
    log = (tmp_path / "b.log").read_text()
    assert log.count("COMPLETE") >= 3 and f"trial {retry.number:4d} COMPLETE" in log  # B ran the retry
