"""`vtp budget`: the error budget of the next force, on the tiny scene written with --oracle_state."""

from __future__ import annotations

import json

import pytest

from vtp.data.datamodule import ShardDataModule
from vtp.evaluation.baselines import fit_baselines
from vtp.evaluation.error_budget import BUDGET_FIGURE, BUDGET_FILE, BUDGET_TABLE, ROW_NAMES, run_budget, shares

from conftest import REPO, run_vtp, vtp_stderr

FLOOR = REPO / "docs" / "results" / "force_floor" / "floor.json"
TINY_FIT = ["--max_iter", "5", "--gru_epochs", "2", "--quiet"]


@pytest.fixture(scope="module")
def oracle_data(tiny_variant):
    return tiny_variant(oracle_state=True)


def test_every_row_is_written_and_a_rerun_keeps_them(oracle_data, tmp_path, capsys):
    out = tmp_path / "budget"
    run_vtp(["budget", "--data", str(oracle_data), "--out", str(out), "--reference", "0.3", "--floor", str(FLOOR),
             *TINY_FIT])
    result = json.loads((out / BUDGET_FILE).read_text())
    assert list(result["rows"]) == list(ROW_NAMES)
    assert result["floor"]["rmse_force"] == pytest.approx(json.loads(FLOOR.read_text())["floor"]["0.016"]["all"])
    for row in result["rows"].values():
        assert row["rmse_force"] > 0
        assert row["share"] == pytest.approx((0.3 - row["rmse_force"]) / (0.3 - result["floor"]["rmse_force"]))
    widths = {name: row["width"] for name, row in result["rows"].items()}
    assert widths["width_2x"] == 2 * widths["blind"] and widths["width_4x"] == 4 * widths["blind"]
    inputs = [result["rows"][name]["features"] for name in ("blind", "boxes", "friction", "contacts")]
    assert inputs == sorted(inputs) and len(set(inputs)) == 4  # each piece adds features
    assert (out / BUDGET_TABLE).read_text().count("\n| ") == len(ROW_NAMES) + 4  # header, rule, reference, floor
    assert (out / BUDGET_FIGURE).stat().st_size > 0
    capsys.readouterr()
    run_vtp(["budget", "--data", str(oracle_data), "--out", str(out), "--reference", "0.3", "--floor", str(FLOOR),
             *TINY_FIT])
    assert capsys.readouterr().out.count(" kept ") == len(ROW_NAMES)  # resumed: nothing fitted again


def test_the_blind_row_is_the_baselines_mlp_given_velocity(oracle_data, tmp_path):
    result = run_budget(oracle_data, tmp_path, rows=["blind"], progress=False, log=lambda _: None)
    baseline = fit_baselines(ShardDataModule(str(oracle_data), num_workers=0), log=lambda _: None)
    assert result["rows"]["blind"]["rmse_force"] == baseline["models"]["mlp_velocity"]["metrics"]["rmse_force"]
    assert result["floor"] is None and "vtp data floor" in result["floor_missing"]


def test_data_without_the_oracle_files_is_one_line_saying_how_to_write_them(tiny_data, capsys):
    code, err = vtp_stderr(["budget", "--data", str(tiny_data), "--quiet"], in_process=True, capsys=capsys)
    assert code == 2 and err.count("\n") == 1 and "--oracle_state" in err


def test_a_missing_floor_or_model_file_is_one_line(oracle_data, tmp_path, capsys):
    for flag in ("--floor", "--model"):
        code, err = vtp_stderr(["budget", "--data", str(oracle_data), flag, str(tmp_path / "none.json"), "--quiet"],
                               in_process=True, capsys=capsys)
        assert code == 2 and err.count("\n") == 1 and "none.json" in err


def test_the_shares_of_the_gap():
    rows = {"blind": {"group": "information", "rmse_force": 0.20},
            "boxes": {"group": "information", "rmse_force": 0.15},
            "width_2x": {"group": "capacity", "rmse_force": 0.19}}
    shares(rows, reference=0.18, floor=0.08)
    assert rows["blind"]["share"] == pytest.approx(-0.2) and rows["blind"]["step"] is None
    assert rows["boxes"]["share"] == pytest.approx(0.3) and rows["boxes"]["step"] == pytest.approx(0.5)
    assert rows["width_2x"]["share"] == pytest.approx(-0.1) and "step" not in rows["width_2x"]
    shares(rows, reference=None, floor=0.08)
    assert rows["boxes"]["share"] is None
