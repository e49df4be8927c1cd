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

import argparse
import csv
import json
import math
import sys
from datetime import datetime
from pathlib import Path

import numpy as np
import optuna
from optuna.trial import TrialState

from vtp.comparison import BASELINES_FILE, load_baselines, tables
from vtp.sweep import case_name, open_storage

CASES = ("proprio", "vision_prop", "vision_prop_flow")
CASE_LABELS = {"proprio": "only proprioception", "vision_prop": "with vision as input",
               "vision_prop_flow": "with vision as input and output"}
PAPER_LATENTS = (16, 64, 128)
PAPER_TABLE1 = {  # Table 1 of the paper: encoded MI, and the conditioned space's gain in percent
    "proprio": {"encoded": (0.32, 0.33, 0.30), "gain": (9, -3, 7)},
    "vision_prop": {"encoded": (0.17, 0.07, 0.04), "gain": (88, 285, 650)},
    "vision_prop_flow": {"encoded": (0.11, 0.04, 0.04), "gain": (91, 350, 250)},
}
METRICS = ("test/rmse_proprio", "test/rmse_force", "test/baseline_rmse_proprio", "test/baseline_rmse_force",
           "test/rmse_flow", "test/baseline_rmse_flow", "mi_encoded", "mi_conditioned", "mi_gain_percent")
PANELS = (("proprio", "proprioception RMSE [rad, m]"), ("force", "force RMSE [N]"))
NEGLIGIBLE_GAIN = 20.0  # percent: the paper calls +9 / -3 / +7 % "nearly negligible"
MI_EPS = 1e-12


# ----------------------------------------------------------------------------------------- the study


def resolve_study(study: str | None, storage: str | None) -> tuple[str, str]:
    """(storage URL, study name) from a .db / .log path, or a storage URL and an optional study name."""
    if storage is None:
        if study is None:
            raise ValueError("give --study (a study's .db or .log path, or its name with --storage)")
        path = Path(study)
        if path.is_file() or path.suffix in (".db", ".sqlite", ".sqlite3", ".log"):
            if not path.is_file():
                raise FileNotFoundError(f"study storage {path} not found")
            storage, study = (str(path) if path.suffix == ".log" else f"sqlite:///{path.resolve()}"), None
        else:
            default = Path("sweeps_out") / study / f"{study}.db"
            if not default.is_file():
                raise FileNotFoundError(f"{study!r} is not a .db/.log file and {default} does not exist: "
                                        "give --storage URL")
            storage = f"sqlite:///{default.resolve()}"
    names = optuna.study.get_all_study_names(open_storage(storage))
    if study is None:
        if len(names) != 1:
            raise ValueError(f"{storage} holds studies {names}: name one with --study")
        study = names[0]
    elif study not in names:
        raise ValueError(f"no study {study!r} in {storage}; it holds {names}")
    return storage, study


def trial_rows(study: optuna.Study) -> list[dict]:
    """One dict per COMPLETE trial: case, latent size, seed and the recorded metrics (None where absent)."""
    rows = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        attrs, params = t.user_attrs, t.params
        case = attrs.get("modality") or params.get("modality")
        if case is None and "inputs" in attrs:
            case = case_name(attrs["inputs"], attrs["outputs"])
        latent = attrs.get("latent_dim", params.get("model.init_args.latent_dim"))
        row = {"trial": t.number, "case": case or "?", "latent_dim": None if latent is None else int(latent),
               "seed": attrs.get("seed", params.get("seed_everything")), "run_dir": attrs.get("run_dir", ""),
               "checkpoint": attrs.get("checkpoint", "")}
        for key in METRICS:
            value = attrs.get(key)
            row[key] = float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None
        rows.append(row)
    return rows


def _stats(values: list) -> dict:
    v = np.array([x for x in values if x is not None], dtype=float)
    if not len(v):
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else None,
            "min": float(v.min()), "max": float(v.max()), "n": int(len(v))}


def _case_order(cases) -> list[str]:
    return [c for c in CASES if c in cases] + sorted(c for c in cases if c not in CASES)


def summarize(rows: list[dict]) -> list[dict]:
    """Per (case, latent size): the seeds and trials, and mean / std / min / max / n of each metric."""
    out = []
    cases = _case_order({r["case"] for r in rows})
    for case in cases:
        for latent in sorted({r["latent_dim"] for r in rows if r["case"] == case and r["latent_dim"] is not None}):
            group = [r for r in rows if r["case"] == case and r["latent_dim"] == latent]
            cell = {"case": case, "latent_dim": latent, "n_trials": len(group),
                    "seeds": sorted({r["seed"] for r in group if r["seed"] is not None}),
                    "trials": [r["trial"] for r in group]}
            cell.update({key: _stats([r[key] for r in group]) for key in METRICS})
            enc, cond = cell["mi_encoded"]["mean"], cell["mi_conditioned"]["mean"]
            cell["gain_of_means_percent"] = (100.0 * (cond - enc) / enc
                                             if enc is not None and cond is not None and enc > MI_EPS else None)
            out.append(cell)
    return out


def _cell(summary: list[dict], case: str, latent: int) -> dict | None:
    return next((c for c in summary if c["case"] == case and c["latent_dim"] == latent), None)


# ----------------------------------------------------------------------------------------- outputs


def fig8a(summary: list[dict], path: Path, spread: str = "std") -> Path:
    """Fig. 8A: RMSE of proprioception and of force against latent size, per modality case, over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    latents = sorted({c["latent_dim"] for c in summary})
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, (modality, label) in zip(axes, PANELS):
        key, base_key = f"test/rmse_{modality}", f"test/baseline_rmse_{modality}"
        for i, case in enumerate(_case_order({c["case"] for c in summary})):
            cells = [c for c in summary if c["case"] == case and c[key]["n"]]
            if not cells:
                continue
            x = np.array([c["latent_dim"] for c in cells], float)
            mean = np.array([c[key]["mean"] for c in cells])
            if spread == "minmax":
                low, high = np.array([c[key]["min"] for c in cells]), np.array([c[key]["max"] for c in cells])
            else:
                std = np.array([c[key]["std"] if c[key]["std"] is not None else 0.0 for c in cells])
                low, high = mean - std, mean + std
            line, = ax.plot(x, mean, "o-", color=f"C{i}", label=CASE_LABELS.get(case, case))
            ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
        baselines = [c[base_key]["mean"] for c in summary if c[base_key]["n"]]
        if baselines:
            ax.axhline(float(np.mean(baselines)), color="0.4", linestyle="--", label="persistence (s_t+1 = s_t)")
        if latents:
            ax.set_xscale("log", base=2)
            ax.set_xticks(latents, [str(v) for v in latents])
            ax.minorticks_off()
        ax.set(xlabel="latent size", ylabel=label, title=modality)
        ax.grid(alpha=0.3)
    band = "min-max" if spread == "minmax" else "±1 std"
    axes[0].legend(fontsize=8, title=f"mean over seeds, band {band}", title_fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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
    for case in _case_order(cases):
        paper = PAPER_TABLE1.get(case)
        for space, key in (("encoded MI", "mi_encoded"), ("conditioned gain %", "gain_of_means_percent")):
            cells, values = [], []
            for latent in latents:
                cell = _cell(summary, case, latent)
                value = None if cell is None else cell[key] if key == "gain_of_means_percent" else cell[key]["mean"]
                std = None if cell is None or key == "gain_of_means_percent" else cell[key]["std"]
                text = _fmt(value, percent=key != "mi_encoded", std=std)
                if with_paper and paper and latent in PAPER_LATENTS:
                    ref = paper["encoded" if key == "mi_encoded" else "gain"][PAPER_LATENTS.index(latent)]
                    text += f" ({ref:.2f})" if key == "mi_encoded" else f" ({ref:+d}%)"
                cells.append(text)
                values.append("" if value is None else f"{value:.6g}")
            md.append(f"| {CASE_LABELS.get(case, case)} | {space} | " + " | ".join(cells) + " |")
            rows.append([case, "encoded_mi" if key == "mi_encoded" else "conditioned_gain_percent", *values])
    return "\n".join(md), rows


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
    with path.open("w", newline="") as f:
        if rows and isinstance(rows[0], dict):
            fields = list(dict.fromkeys(k for r in rows for k in r))
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows({k: (";".join(map(str, v)) if isinstance(v, list) else v) for k, v in r.items()}
                             for r in rows)
        else:
            csv.writer(f).writerows(rows)


# ----------------------------------------------------------------------------------------- findings


def _verdict(hits: int, total: int) -> str:
    if total == 0:
        return "Cannot tell"
    return "Reproduced" if hits == total else ("Partly reproduced" if hits else "Not reproduced")


def _seed_spread(a: dict, b: dict) -> float:
    """The combined seed spread of two cells' metric, sqrt(std_a² + std_b²) (0 with one seed each)."""
    return math.hypot(a["std"] or 0.0, b["std"] or 0.0)


def _clearly_below(a: dict, b: dict) -> bool:
    """Mean ``a`` below mean ``b`` by more than their combined seed spread (any amount with one seed each)."""
    return a["mean"] < b["mean"] - _seed_spread(a, b)


def _compare(summary, key: str, case: str, ref: str, latents) -> tuple[list[str], int, int, int]:
    """Percent differences of ``case`` against ``ref`` per latent size; how many clearly lower (beyond the
    seed spread), how many compared, how many within the spread."""
    parts, lower, total, within = [], 0, 0, 0
    for latent in latents:
        a, b = _cell(summary, case, latent), _cell(summary, ref, latent)
        if a is None or b is None or not a[key]["n"] or not b[key]["n"]:
            continue
        diff = 100.0 * (a[key]["mean"] - b[key]["mean"]) / b[key]["mean"]
        total += 1
        lower += _clearly_below(a[key], b[key])
        within += abs(a[key]["mean"] - b[key]["mean"]) <= _seed_spread(a[key], b[key])
        parts.append(f"{diff:+.1f}% at {latent}")
    return parts, lower, total, within


def findings(summary: list[dict]) -> tuple[list[str], list[str]]:
    """One sentence per finding of the paper (Fig. 8A, then Table 1): does this sweep reproduce it?"""
    latents = sorted({c["latent_dim"] for c in summary})
    cases = {c["case"] for c in summary}
    vision = [c for c in ("vision_prop", "vision_prop_flow") if c in cases]
    fig, tab = [], []

    def spread_note(within, total):
        if not total:
            return ""
        return f" ({within} of {total} differences lie within the seed spread)" if within else ""

    for key, claim in (("test/rmse_proprio", "Vision slightly improves the proprioception prediction"),
                       ("test/rmse_force", "Vision enables a finer force estimation")):
        if "proprio" not in cases or not vision:
            fig.append(f"**{claim}.** Cannot tell: the sweep needs the only-proprioception case and a vision case.")
            continue
        for case in vision:
            parts, lower, total, within = _compare(summary, key, case, "proprio", latents)
            fig.append(f"**{claim}** ({CASE_LABELS[case]} vs only proprioception). {_verdict(lower, total)}: "
                       f"{key.removeprefix('test/')} {', '.join(parts) or 'no common latent size'}"
                       f"{spread_note(within, total)}.")
    if "proprio" in cases:
        parts, lower, total, _ = [], 0, 0, 0
        for latent in latents:
            cell = _cell(summary, "proprio", latent)
            if cell and cell["test/rmse_proprio"]["n"] and cell["test/baseline_rmse_proprio"]["n"]:
                ours, base = cell["test/rmse_proprio"]["mean"], cell["test/baseline_rmse_proprio"]["mean"]
                total += 1
                lower += ours < base
                parts.append(f"{ours:.4g} vs {base:.4g} at {latent}")
        fig.append(f"**Proprioception is reliable without any fusion** (only-proprioception model vs the persistence "
                   f"baseline s_t+1 = s_t). {_verdict(lower, total)}: {', '.join(parts) or 'no data'}.")
    for case in vision:
        cells = [c for c in summary if c["case"] == case and c["test/rmse_force"]["n"]]
        claim = f"**A larger latent space improves force prediction, with more variance** ({CASE_LABELS[case]})."
        if len(cells) < 2:
            fig.append(f"{claim} Cannot tell: fewer than two latent sizes.")
            continue
        small, large = cells[0], cells[-1]
        improves = _clearly_below(large["test/rmse_force"], small["test/rmse_force"])
        s_small, s_large = small["test/rmse_force"]["std"], large["test/rmse_force"]["std"]
        text = (f"force RMSE {small['test/rmse_force']['mean']:.4g} at {small['latent_dim']} -> "
                f"{large['test/rmse_force']['mean']:.4g} at {large['latent_dim']}")
        if s_small is None or s_large is None:
            variance, var_text = None, "; variance: cannot tell with one seed"
        else:
            variance = s_large > s_small
            var_text = f"; std over seeds {s_small:.3g} -> {s_large:.3g}"
        verdict = ("Reproduced" if improves and variance else "Partly reproduced" if improves or variance
                   else "Not reproduced")
        if variance is None:
            verdict = "Reproduced (improvement only)" if improves else "Not reproduced"
        fig.append(f"{claim} {verdict}: {text}{var_text}.")

    gains = {(c["case"], c["latent_dim"]): c["gain_of_means_percent"] for c in summary}
    if "proprio" in cases:
        values = [(latent, gains.get(("proprio", latent))) for latent in latents if gains.get(("proprio", latent)) is not None]
        small = sum(abs(g) <= NEGLIGIBLE_GAIN for _, g in values)
        tab.append(f"**The information gain is nearly negligible with only proprioception** (paper +9/-3/+7%; we count "
                   f"|gain| <= {NEGLIGIBLE_GAIN:.0f}%). {_verdict(small, len(values))}: "
                   + (", ".join(f"{g:+.0f}% at {latent}" for latent, g in values) or "no finite gain (encoded MI ~ 0)") + ".")
    for case in vision:
        parts, hits, total = [], 0, 0
        for latent in latents:
            g, ref = gains.get((case, latent)), gains.get(("proprio", latent))
            if g is None or ref is None:
                continue
            total += 1
            hits += g > ref
            parts.append(f"{g:+.0f}% vs {ref:+.0f}% at {latent}")
        tab.append(f"**With vision the information gain increases notably** ({CASE_LABELS[case]} vs only "
                   f"proprioception). {_verdict(hits, total)}: {', '.join(parts) or 'no comparable finite gains'}.")
        parts, hits, total = [], 0, 0
        for latent in latents:
            a, b = _cell(summary, case, latent), _cell(summary, "proprio", latent)
            if a is None or b is None or a["mi_encoded"]["mean"] is None or b["mi_encoded"]["mean"] is None:
                continue
            total += 1
            hits += _clearly_below(a["mi_encoded"], b["mi_encoded"])
            parts.append(f"{a['mi_encoded']['mean']:.3f} vs {b['mi_encoded']['mean']:.3f} at {latent}")
        enc = [(c["latent_dim"], c["mi_encoded"]) for c in summary
               if c["case"] == case and c["mi_encoded"]["mean"] is not None]
        claim = (f"**With vision the encoded space holds less force topology, the less the larger it is** "
                 f"({CASE_LABELS[case]}; paper 0.17/0.07/0.04 and 0.11/0.04/0.04 vs 0.32/0.33/0.30).")
        if all(c["mi_encoded"]["mean"] is None or c["mi_encoded"]["mean"] <= MI_EPS for c in summary):
            tab.append(f"{claim} Cannot tell: the encoded MI estimate is 0 everywhere (too few test samples?).")
            continue
        falls = len(enc) >= 2 and _clearly_below(enc[-1][1], enc[0][1])
        trend = (f"; it {'falls' if falls else 'does not fall beyond the seed spread'} from {enc[0][1]['mean']:.3f} at "
                 f"{enc[0][0]} to {enc[-1][1]['mean']:.3f} at {enc[-1][0]}" if len(enc) >= 2
                 else "; the trend needs two latent sizes or more")
        verdict = _verdict(hits + falls, total + (len(enc) >= 2))
        tab.append(f"{claim} {verdict}: encoded MI {', '.join(parts) or 'not comparable'}{trend}.")
    return fig, tab


# ----------------------------------------------------------------------------------------- report


def rmse_markdown(summary: list[dict], spread: str) -> str:
    header = "| input modalities | latent size | seeds | proprio RMSE | force RMSE | persistence proprio | persistence force |"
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
    configs = [Path(r["run_dir"]) / "config.yaml" for r in rows if r["run_dir"]]
    config = next((c for c in configs if c.is_file()), None)
    if root is None and config is not None:
        import yaml

        root = ((yaml.safe_load(config.read_text()) or {}).get("data") or {}).get("init_args", {}).get("root")
    return Path(root) if root else None


def baselines_section(root: Path | None) -> list[str]:
    """report.md's baseline rows (`vtp baselines` of the study's data folder), or nothing where there are none."""
    baselines = load_baselines(root)
    if baselines is None:
        return []
    return ["## Baselines on the test split", "",
            f"From `{root / BASELINES_FILE}` (`vtp baselines`: fitted on {baselines['n_train']} training samples, "
            f"scored on {baselines['n_test']} test samples); each trial's own contact metrics are in its "
            "test_metrics.json.", "", tables(baselines), ""]


def write_report(storage: str, study_name: str, out: Path, spread: str = "std") -> dict:
    """All report files for one study; returns their paths and the summary."""
    study = optuna.load_study(study_name=study_name, storage=open_storage(storage))
    trials = study.get_trials(deepcopy=False)
    counts = {s.name: n for s in TrialState if (n := sum(t.state == s for t in trials))}
    rows = trial_rows(study)
    if not rows:
        raise ValueError(f"study {study_name!r} has no COMPLETE trial yet ({counts or 'no trials'})")
    summary = summarize(rows)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"fig8a": fig8a(summary, out / "fig8a.png", spread)}
    md_table, csv_rows = table1(summary)
    (paths_md := out / "table1.md").write_text(md_table + "\n")
    _write_csv(out / "table1.csv", csv_rows)
    records = rmse_records(summary)
    _write_csv(out / "rmse.csv", records)
    (out / "rmse.json").write_text(json.dumps({"study": study_name, "spread": spread, "cells": records}, indent=1))
    _write_csv(out / "trials.csv", rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    paths.update(table1_md=paths_md, table1_csv=out / "table1.csv", rmse_csv=out / "rmse.csv",
                 rmse_json=out / "rmse.json", trials_csv=out / "trials.csv", summary_json=out / "summary.json")

    fig_findings, table_findings = findings(summary)
    mi_meta = next((t.user_attrs for t in trials if t.state == TrialState.COMPLETE and "mi_n_samples" in t.user_attrs), {})
    fixed = study.user_attrs.get("fixed") or {}
    run_root = Path(rows[0]["run_dir"]).parent if rows[0]["run_dir"] else out.parent
    storage_arg = storage.removeprefix("sqlite:///") if storage.startswith("sqlite:///") else storage
    dashboard_url = storage if "://" in storage else storage_arg
    md_paper, _ = table1(summary, with_paper=True)
    text = [
        f"# vtp report: study `{study_name}`",
        "",
        f"Generated {datetime.now():%Y-%m-%d %H:%M} from `{storage}`. Trials: "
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
        *baselines_section(study_data_root(study, rows)),
        "## Table 1: mutual information between latent topology and force",
        "",
        "Cells: ours (the paper's). Encoded MI: mean ± sample std over seeds of MI(distance from the encoded "
        "space's centroid, force); conditioned gain: 100 (MI_conditioned - MI_encoded) / MI_encoded of the mean MIs. "
        f"Our MI is scikit-learn's k-NN estimate (k = 3, nats) on {mi_meta.get('mi_n_samples', '?')} "
        f"{mi_meta.get('mi_split', 'test')} samples per trial, force = {mi_meta.get('mi_force_summary', '?')} "
        f"({mi_meta.get('mi_force', 'force')}); the paper does not name its estimator, so compare the patterns "
        "more than the values. `–`: no trial, or no finite gain (encoded MI ~ 0).",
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
    (out / "report.md").write_text("\n".join(text))
    paths["report_md"] = out / "report.md"
    return {"paths": paths, "summary": summary, "rows": rows, "counts": counts}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vtp report", description=__doc__.split("\n\n")[0])
    p.add_argument("--study", help="the study's .db (or journal .log) path, or its name (with --storage)")
    p.add_argument("--storage", help="storage URL (sqlite:///..., postgresql://..., journal:PATH)")
    p.add_argument("--out", help="output folder (default: report/ beside the .db, else sweeps_out/<study>/report)")
    p.add_argument("--spread", choices=("std", "minmax"), default="std", help="spread over seeds in the figure")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        storage, name = resolve_study(args.study, args.storage)
        if args.out:
            out = Path(args.out)
        elif storage.startswith("sqlite:///"):
            out = Path(storage.removeprefix("sqlite:///")).parent / "report"
        else:
            out = Path("sweeps_out") / name / "report"
        result = write_report(storage, name, out, args.spread)
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"vtp report: {err}", file=sys.stderr)
        return 2
    print(f"vtp report: {len(result['rows'])} COMPLETE trial(s) of {name!r} -> {result['paths']['report_md']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
