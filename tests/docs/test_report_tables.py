"""The raw reports that docs/results links to, as the commands write them: `vtp control`'s targets are a table
(not a Python dict), and `vtp report` shows the paths under the working directory relative to it (no machine's
folders)."""

from __future__ import annotations

import re

from vtp.cli import main
from vtp.study.report import from_here

from conftest import task_yaml


def test_vtp_control_writes_its_targets_as_a_table(velocity_checkpoint, tmp_path):
    task = task_yaml(tmp_path, "avoid")
    out = tmp_path / "out"
    assert main(["control", "--ckpt_path", str(velocity_checkpoint), "--task", str(task), "--controllers",
                 "learned,random", "--out", str(out), "--quiet"]) == 0
    report = (out / "avoid" / "report.md").read_text()
    targets = report.split("Targets:\n\n", 1)[1].split("\n\n", 1)[0].splitlines()
    assert targets[:2] == ["| target | wanted | verdict | measured |", "| --- | --- | --- | --- |"], targets
    assert [row.split(" | ")[0] for row in targets[2:]] == ["| vs_random", "| plan_ms"], targets
    assert re.fullmatch(r"\| plan_ms \| <= 100 ms per step \| (met|\*\*missed\*\*) \| learned mean [\d.]+, "
                        r"learned p95 [\d.]+ \|", targets[3]), targets[3]
    assert not re.search(r"\{'[^']*': ", report), report


def test_vtp_report_shows_paths_under_the_working_directory_relative_to_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    text = (f"from `sqlite:///{tmp_path}/sweeps_out/grid/grid.db`\n"
            f"tensorboard --logdir {tmp_path}/sweeps_out/grid\noptuna-dashboard sqlite:////elsewhere/grid.db")
    assert from_here(text) == ("from `sqlite:///sweeps_out/grid/grid.db`\ntensorboard --logdir sweeps_out/grid\n"
                               "optuna-dashboard sqlite:////elsewhere/grid.db")
