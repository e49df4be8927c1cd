"""Every results script under docs/results (the scripts behind the figures of its READMEs), run as their usage
lines say (a process started in the repository root) on the tiny data and tiny checkpoints with the heads each
reads: each exits 0 and prints its table. Their numbers at these sizes mean nothing."""

from __future__ import annotations

import re

import pytest

from conftest import REPO, start_scripts, task_yaml

RESULTS = REPO / "docs" / "results"

SCRIPTS = {  # script under docs/results: (its arguments, from the fixtures by name; a line it prints)
    "control/foresight/distance_on_test.py":
        (lambda f: [f["distance_checkpoint"], "--data", f["tiny_data"]], r"lag 1: corr .*, rmse [\d.]+ cm"),
    "control/foresight/distance_fed_back.py":
        (lambda f: [f["distance_checkpoint"], "--data", f["tiny_data"]], r"measured proprio t\+1: corr .*, rmse"),
    "control/foresight/violations.py":  # prints only at a violation or a success: the exit code says it ran
        (lambda f: [f["distance_checkpoint"], task_yaml(f["folder"], "avoid"), "1", "1"], r""),
    "control/next_distance/next_distance_on_test.py":
        (lambda f: [f["next_distance_checkpoint"], "--data", f["tiny_data"]], r"step 2 \(fed back.*\): corr .*, rmse"),
    "control/next_distance/privileged_next_distance.py":
        (lambda f: ["--data", f["tiny_data"], "--epochs", "2"],
         r"MLP on proprio, velocity, action, object_distance, boxes: corr .*, rmse"),
    "control/planning_time/ab_timing.py":
        (lambda f: [f["next_distance_checkpoint"], "--rounds", "1"],
         r"packed layers, .*\(avoid_foresight\.yaml\) .*x the first"),
}


@pytest.fixture(scope="module")
def script_runs(tiny_data, distance_checkpoint, next_distance_checkpoint, tmp_path_factory):
    """The six runs, started together (two at a time) once their checkpoints are fitted."""
    fixtures = {"tiny_data": tiny_data, "distance_checkpoint": distance_checkpoint,
                "next_distance_checkpoint": next_distance_checkpoint, "folder": tmp_path_factory.mktemp("results")}
    return start_scripts({script: [RESULTS / script, *arguments(fixtures)]
                          for script, (arguments, _) in SCRIPTS.items()})


# results scripts that another test runs: the MuJoCo recorder needs mujoco and writes data, not tables
TESTED_ELSEWHERE = {"mujoco_finger/record.py": "tests/robots/test_mujoco_finger.py"}


def test_every_results_script_has_its_run():
    assert sorted(str(p.relative_to(RESULTS)) for p in RESULTS.rglob("*.py")) == sorted([*SCRIPTS, *TESTED_ELSEWHERE])
    assert all((REPO / test).is_file() for test in TESTED_ELSEWHERE.values())


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_results_script_runs_on_the_tiny_data(script, script_runs):
    proc = script_runs[script].result()
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert re.search(SCRIPTS[script][1], proc.stdout), proc.stdout[-3000:]
