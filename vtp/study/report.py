"""`vtp report`: the paper's Fig. 8A and Table 1 from the COMPLETE trials of a `vtp sweep` study.

    vtp report --study sweeps_out/paper_grid/paper_grid.db [--out DIR] [--spread std|minmax]
    vtp report --study paper_grid --storage postgresql://... --out DIR

Writes into DIR (default: `report/` beside the study's .db, else sweeps_out/<study>/report):
fig8a.png (RMSE of proprioception and force against latent size, one line per modality case, mean and
spread over seeds, the persistence baseline dashed), table1.md / table1.csv (Table 1's layout: rows
modality case x {encoded MI, conditioned gain %}, columns latent sizes), rmse.csv / rmse.json (the numbers
behind Fig. 8A), trials.csv (one row per COMPLETE trial) and report.md, which ties them together with the
paper's numbers and says, finding by finding, whether the sweep reproduces them.
"""

from __future__ import annotations

import csv
import json
from datetime import datetime
from pathlib import Path

import optuna
from optuna.trial import TrialState

from vtp.core.cases import CASE_LABELS
from vtp.core.config import read_run_config
from vtp.core.filenames import DATASET_MANIFEST, RUN_CONFIG
from vtp.core.files import atomic_file, output_folder, write_text
from vtp.core.layout import Layout, LayoutError
from vtp.data.dataset_layout import layout_of
from vtp.data.integrity import ManifestError, read_manifest
from vtp.evaluation.against_baselines import BASELINES_FILE, load_baselines, tables
from vtp.study.case_table import beside_markdown, case_cells
from vtp.study.fig8a import fig8a
from vtp.study.findings import PAPER_LATENTS, PAPER_TABLE1, findings
from vtp.study.storage import open_storage, shown
from vtp.study.summary import METRICS, MI_EPS, case_order, find_cell, summarize, trial_rows


def _fmt(value, digits: int = 3, percent: bool = False, std=None) -> str:
    if value is None:
        return "–"
    text = f"{value:+.0f}%" if percent else f"{value:.{digits}f}"
    if std is not None:
        text += f" ± {std:.0f}" if percent else f" ± {std:.{digits}f}"
    return text


def table1(summary: list[dict], with_paper: bool = False) -> tuple[str, list[list]]:
    """Table 1's layout, markdown and CSV rows: case x {encoded MI, conditioned gain %} by latent size."""
    latents = sorted({c["latent_dim"] for c in summary} | (set(PAPER_LATENTS) if with_paper else set()))
    cases = {c["case"] for c in summary} | (set(PAPER_TABLE1) if with_paper else set())
    header = ["input modalities", "latent space", *[str(v) for v in latents]]
    md = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    rows = [["case", "latent_space", *[str(v) for v in latents]]]
    for case in case_order(cases):
        paper = PAPER_TABLE1.get(case)
        for space, key in (("encoded MI", "mi_encoded"), ("conditioned gain %", "gain_of_means_percent")):
            cells, values = [], []
            for latent in latents:
                cell = find_cell(summary, case, latent)
                value = None if cell is None else cell[key] if key == "gain_of_means_percent" else cell[key]["mean"]
                std = None if cell is None or key == "gain_of_means_percent" else cell[key]["std"]
                text = _fmt(value, percent=key != "mi_encoded", std=std)
                if value is None and cell is not None and key == "gain_of_means_percent":
                    text = _no_gain(cell)
                if with_paper and paper and latent in PAPER_LATENTS:
                    ref = paper["encoded" if key == "mi_encoded" else "gain"][PAPER_LATENTS.index(latent)]
                    text += f" ({ref:.2f})" if key == "mi_encoded" else f" ({ref:+d}%)"
                cells.append(text)
                values.append("" if value is None else f"{value:.6g}")
            md.append(f"| {CASE_LABELS.get(case, case)} | {space} | " + " | ".join(cells) + " |")
            rows.append([case, "encoded_mi" if key == "mi_encoded" else "conditioned_gain_percent", *values])
    return "\n".join(md), rows


def _no_gain(cell: dict) -> str:
    """A Table 1 cell whose conditioned gain is undefined, saying why: a gain is relative to the encoded MI, which
    is 0 (the estimator clips it there), or an MI was not measured."""
    encoded, conditioned = cell["mi_encoded"]["mean"], cell["mi_conditioned"]["mean"]
    if encoded is None or conditioned is None:
        return "– (no MI measured)"
    if encoded <= MI_EPS:
        return f"undefined: encoded MI 0, conditioned {conditioned:.3f}"
    return "–"


def rmse_records(summary: list[dict]) -> list[dict]:
    out = []
    for c in summary:
        rec = {"case": c["case"], "latent_dim": c["latent_dim"], "n_trials": c["n_trials"], "seeds": c["seeds"]}
        for key in METRICS[:6]:
            if c[key]["n"]:
                name = key.removeprefix("test/")
                rec.update({f"{name}_{s}": c[key][s] for s in ("mean", "std", "min", "max")})
        out.append(rec)
    return out


def _write_csv(path: Path, rows: list[list] | list[dict]) -> None:
    with atomic_file(path, "w", newline="") as f:
        if rows and isinstance(rows[0], dict):
            fields = list(dict.fromkeys(k for r in rows for k in r))
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows({k: (";".join(map(str, v)) if isinstance(v, list) else v) for k, v in r.items()}
                             for r in rows)
        else:
            csv.writer(f).writerows(rows)


def rmse_markdown(summary: list[dict], spread: str) -> str:
    header = ("| input modalities | latent size | seeds | proprio RMSE | force RMSE | persistence proprio "
              "| persistence force |")
    lines = [header, "| --- | --- | --- | --- | --- | --- | --- |"]

    def cell(s: dict) -> str:
        if not s["n"]:
            return "–"
        if spread == "minmax" and s["n"] > 1:
            return f"{s['mean']:.4f} [{s['min']:.4f}, {s['max']:.4f}]"
        return f"{s['mean']:.4f}" + (f" ± {s['std']:.4f}" if s["std"] is not None else "")

    for c in summary:
        lines.append(f"| {CASE_LABELS.get(c['case'], c['case'])} | {c['latent_dim']} | {c['n_trials']} | "
                     f"{cell(c['test/rmse_proprio'])} | {cell(c['test/rmse_force'])} | "
                     f"{cell(c['test/baseline_rmse_proprio'])} | {cell(c['test/baseline_rmse_force'])} |")
    return "\n".join(lines)


def study_data_root(study: optuna.Study, rows: list[dict]) -> Path | None:
    """The data folder the study trained on: its fixed overrides, else a trial's saved LightningCLI config."""
    root = (study.user_attrs.get("fixed") or {}).get("data.init_args.root")
    runs = [Path(r["run_dir"]) for r in rows if r["run_dir"]]
    run = next((r for r in runs if (r / RUN_CONFIG).is_file()), None)
    if root is None and run is not None:
        root = (read_run_config(run).get("data") or {}).get("init_args", {}).get("root")
    return Path(root) if root else None


def study_layout(root: Path | None) -> Layout | None:
    """The robot of the study's data folder (its dataset.json's layout), whose units the figures name; None where
    the folder or its layout cannot be read."""
    if root is None:
        return None
    try:
        return layout_of(read_manifest(root), str(root / DATASET_MANIFEST))
    except (ManifestError, LayoutError, OSError):
        return None


def baselines_section(root: Path | None, rows: list[dict] | None = None) -> list[str]:
    """report.md's baseline rows (`vtp baselines` of the study's data folder), or nothing where there are none;
    with the trials' ``rows``, first each case's contact metrics beside the main baselines."""
    baselines = load_baselines(root)
    if baselines is None:
        return []
    beside = []
    if rows:
        beside = ["### Each case beside the baselines", "",
                  "Mean ± sample std over seeds of each trial's test_metrics.json; minutes: wall time per trial, "
                  "training, testing and the trial's MI together.", "",
                  beside_markdown(case_cells(rows), baselines), ""]
    return ["## Baselines on the test split", "", *beside,
            f"From `{root / BASELINES_FILE}` (`vtp baselines`: fitted on {baselines['n_train']} training samples, "
            f"scored on {baselines['n_test']} test samples); each trial's own contact metrics are in its "
            "test_metrics.json.", "", tables(baselines), ""]


def from_here(text: str) -> str:
    """``text`` with the working directory's absolute path left out of the paths it shows (the study's database,
    the run folders): they read relative to where `vtp report` ran, as the commands that made them were typed,
    and a report names no machine's folders."""
    return text.replace(f"{Path.cwd()}/", "")


def write_report(storage: str, study_name: str, out: Path, spread: str = "std") -> dict:
    """All report files for one study; returns their paths and the summary."""
    study = optuna.load_study(study_name=study_name, storage=open_storage(storage, create=False))
    trials = study.get_trials(deepcopy=False)
    counts = {s.name: n for s in TrialState if (n := sum(t.state == s for t in trials))}
    rows = trial_rows(study)
    if not rows:
        raise ValueError(f"study {study_name!r} has no COMPLETE trial yet ({counts or 'no trials'})")
    summary = summarize(rows)
    out = output_folder(out)
    paths = {"fig8a": fig8a(summary, out / "fig8a.png", spread, study_layout(study_data_root(study, rows)))}
    md_table, csv_rows = table1(summary)
    write_text(paths_md := out / "table1.md", md_table + "\n")
    _write_csv(out / "table1.csv", csv_rows)
    records = rmse_records(summary)
    _write_csv(out / "rmse.csv", records)
    write_text(out / "rmse.json", json.dumps({"study": study_name, "spread": spread, "cells": records}, indent=1))
    _write_csv(out / "trials.csv", rows)
    write_text(out / "summary.json", json.dumps(summary, indent=1))
    paths.update(table1_md=paths_md, table1_csv=out / "table1.csv", rmse_csv=out / "rmse.csv",
                 rmse_json=out / "rmse.json", trials_csv=out / "trials.csv", summary_json=out / "summary.json")

    fig_findings, table_findings = findings(summary)
    mi_meta = next((t.user_attrs for t in trials
                    if t.state == TrialState.COMPLETE and "mi_n_samples" in t.user_attrs), {})
    fixed = study.user_attrs.get("fixed") or {}
    run_root = Path(rows[0]["run_dir"]).parent if rows[0]["run_dir"] else out.parent
    dashboard_url = shown(storage)  # report.md shows no password
    md_paper, _ = table1(summary, with_paper=True)
    text = [
        f"# vtp report: study `{study_name}`",
        "",
        f"Generated {datetime.now():%Y-%m-%d %H:%M} from `{shown(storage)}`. Trials: "
        + ", ".join(f"{n} {s}" for s, n in counts.items()) + f"; this report uses the {len(rows)} COMPLETE ones"
        f" ({len(summary)} cells of modality case x latent size, trials (seeds) per cell: "
        f"{sorted({c['n_trials'] for c in summary})}).",
        f"Fixed overrides of the sweep: {', '.join(f'`{k}={v}`' for k, v in fixed.items()) or 'none'}.",
        "",
        "## Fig. 8A: proprioception and force prediction against latent size",
        "",
        "![Fig. 8A](fig8a.png)",
        "",
        f"Test-split RMSE of the best checkpoint (by val/loss), physical units, mean over seeds "
        f"({'min-max' if spread == 'minmax' else '± sample std'}); numbers in `rmse.csv` / `rmse.json`.",
        "",
        rmse_markdown(summary, spread),
        "",
        "The paper gives no numbers for Fig. 8A; its findings are: vision slightly improves the proprioception "
        "prediction, which is reliable without any fusion, and enables a finer force estimation; a larger latent "
        "space improves force prediction, with more variance. Ours (a difference counts only where it exceeds "
        "the combined seed spread, sqrt(std_a² + std_b²)):",
        "",
        *[f"- {s}" for s in fig_findings],
        "",
        *baselines_section(study_data_root(study, rows), rows),
        "## Table 1: mutual information between latent topology and force",
        "",
        "Cells: ours (the paper's). Encoded MI: mean ± sample std over seeds of MI(distance from the encoded "
        "space's centroid, force); conditioned gain: 100 (MI_conditioned - MI_encoded) / MI_encoded of the mean MIs. "
        f"Our MI is scikit-learn's k-NN estimate (k = 3, nats) on {mi_meta.get('mi_n_samples', '?')} "
        f"{mi_meta.get('mi_split', 'test')} samples per trial, force = {mi_meta.get('mi_force_summary', '?')} "
        f"({mi_meta.get('mi_force', 'force')}); the paper does not name its estimator, so compare the patterns "
        "more than the values. `–`: no trial; a gain over an encoded MI of 0 is undefined, and the cell says so "
        "with the conditioned MI.",
        "",
        md_paper,
        "",
        *[f"- {s}" for s in table_findings],
        "",
        "## Files",
        "",
        "`fig8a.png`; `table1.md`, `table1.csv` (ours only, means); `rmse.csv`, `rmse.json`; `trials.csv` "
        "(one row per COMPLETE trial, with its run folder and checkpoint); `summary.json` (every statistic).",
        "",
        "## Browse the sweep",
        "",
        "```",
        "pip install '.[dashboard]'          # optuna-dashboard is an optional extra",
        f"optuna-dashboard {dashboard_url}",
        f"tensorboard --logdir {run_root}",
        "```",
        "",
    ]
    write_text(out / "report.md", from_here("\n".join(text)))
    paths["report_md"] = out / "report.md"
    return {"paths": paths, "summary": summary, "rows": rows, "counts": counts}
