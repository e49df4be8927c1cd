"""What `vtp control` writes: results.json (every episode, the summary, the targets), report.md (the table)
and force_over_time.png (a few episodes, every controller), plus model_error.png (the learned model's error
along the executed trajectories, vtp.control.diagnostics).

Targets (the issue's): the learned planner's success rate at least 3x random's and within 20 points of the
privileged planner's (on the episodes both ran), and at most 100 ms per step to choose an action.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from vtp.core.files import output_folder, save_figure, write_text

TARGET_RATIO, TARGET_GAP, TARGET_MS = 3.0, 0.20, 100.0
COLORS = {"learned": "tab:blue", "privileged": "tab:green", "reactive": "tab:orange", "random": "tab:gray"}


def _mean(values) -> float | None:
    return float(np.mean(values)) if len(values) else None


def summarise(records: list[dict]) -> dict:
    ms = [m for r in records for m in r["plan_ms"]]
    times = [r["time_to_success_s"] for r in records if r["success"]]
    return {
        "episodes": len(records), "successes": sum(r["success"] for r in records),
        "success_rate": _mean([float(r["success"]) for r in records]),
        "force_error_N": _mean([r["force_error"] for r in records]),
        "time_to_success_s": _mean(times),
        "plan_ms_mean": _mean(ms), "plan_ms_p95": float(np.percentile(ms, 95)) if ms else None,
        "steps": len(ms),
    }


def targets(records: dict[str, list[dict]], summary: dict[str, dict]) -> dict:
    out: dict = {}
    learned = summary.get("learned")
    if learned is None:
        return out
    if "random" in summary:
        rate, base = learned["success_rate"], summary["random"]["success_rate"]
        out["vs_random"] = {"learned": rate, "random": base, "target": f">= {TARGET_RATIO:g}x random and above 0",
                            "met": rate > 0 and rate >= TARGET_RATIO * base}
    if "privileged" in summary:
        shared = {r["episode"] for r in records["privileged"]}
        mine = [float(r["success"]) for r in records["learned"] if r["episode"] in shared]
        rate, top = _mean(mine), summary["privileged"]["success_rate"]
        out["vs_privileged"] = {"learned": rate, "privileged": top, "episodes": len(shared),
                                "target": f"within {TARGET_GAP * 100:g} points",
                                "met": rate is not None and top - rate <= TARGET_GAP}
    out["plan_ms"] = {"learned_mean": learned["plan_ms_mean"], "learned_p95": learned["plan_ms_p95"],
                      "target": f"<= {TARGET_MS:g} ms per step", "met": learned["plan_ms_mean"] <= TARGET_MS}
    return out


def _fmt(value, digits: int = 2, pct: bool = False) -> str:
    if value is None:
        return "–"
    return f"{value * 100:.0f}%" if pct else f"{value:.{digits}f}"


def _checkpoints(path) -> str:
    if isinstance(path, list):
        return (f"an ensemble of {len(path)} checkpoints (the cost averaged over them): "
                + ", ".join(f"`{p}`" for p in path))
    return f"checkpoint `{path}`"


def markdown(task: str, meta: dict, summary: dict, goals: dict, diagnostics: dict) -> str:
    value = "chosen link's force vs target, last 1 s" if task == "touch" else "peak link force above the limit"
    lines = [f"# `vtp control --task {task}`", "", meta["description"], "",
             f"Episodes: the data scene's episodes 0..N-1 of seed {meta['seed']} ({meta['scene']}); "
             f"{_checkpoints(meta['ckpt_path'])}.", "",
             f"| controller | episodes | success rate | force error (N, {value}) | time to success (s) | "
             "planning ms/step (mean / p95) | budget |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, s in summary.items():
        lines.append(f"| {name} | {s['episodes']} | {_fmt(s['success_rate'], pct=True)} ({s['successes']}) | "
                     f"{_fmt(s['force_error_N'], 3)} | {_fmt(s['time_to_success_s'], 1)} | "
                     f"{_fmt(s['plan_ms_mean'], 1)} / {_fmt(s['plan_ms_p95'], 1)} | {meta['budgets'].get(name, '')} |")
    lines += ["", "Success rate: episodes that succeeded (touch: the band held for the whole hold; avoid: the goal "
              "reached with no link ever above the limit). Time to success: from the first step to the success, "
              "over the successes (touch includes the hold). Planning: the controller's wall time per step, one "
              "thread, on a CPU that may be shared (the privileged planner steps the simulator for each candidate).",
              "", "Targets:", ""]
    if goals:  # one row per target: what it asks, whether it was met, and the figures it was judged on
        lines += ["| target | wanted | verdict | measured |", "| --- | --- | --- | --- |"]
    for name, t in goals.items():
        shown = ", ".join(f"{k.replace('_', ' ')} {round(v, 3) if isinstance(v, float) else '–' if v is None else v}"
                          for k, v in t.items() if k not in ("met", "target"))
        lines.append(f"| {name} | {t['target']} | {'met' if t['met'] else '**missed**'} | {shown} |")
    if diagnostics:
        lines += diagnostics_markdown(diagnostics)
    lines += ["", "Figures: force_over_time.png" + (", model_error.png" if diagnostics else "") + "."]
    return "\n".join(lines) + "\n"


def diagnostics_markdown(diagnostics: dict) -> list[str]:
    lines = ["", "The learned model along the executed trajectories: from each step, open loop over the actions "
             "executed next, its force for the task against the measured (N):", "",
             "| trajectories of | k (steps ahead) | samples | RMSE model | RMSE persistence | RMSE in contact | "
             "RMSE free | in contact |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, d in diagnostics.items():
        ks = d.get("k", [])
        for i in sorted({0, len(ks) // 2, len(ks) - 1}) if ks else []:
            lines.append(f"| {name} | {ks[i]} | {d['n'][i]} | {_fmt(d['rmse'][i], 3)} | "
                         f"{_fmt(d['rmse_persistence'][i], 3)} | "
                         f"{_fmt(d['rmse_contact'][i], 3)} | {_fmt(d['rmse_free'][i], 3)} | {d['n_contact'][i]} |")
    spread = any("pred_std_mean" in row for d in diagnostics.values() for row in d.get("by_force_k1", []))
    lines += ["", "One step ahead, binned by the measured force: the mean measured and the mean predicted force (N)"
              + (", and the mean predicted standard deviation (the variance head's):" if spread else ":"), "",
              "| trajectories of | measured force | samples | measured mean | predicted mean |"
              + (" predicted std |" if spread else ""),
              "| --- | --- | --- | --- | --- |" + (" --- |" if spread else "")]
    for name, d in diagnostics.items():
        for row in d.get("by_force_k1", []):
            lines.append(f"| {name} | {row['bin']} | {row['n']} | {_fmt(row['true_mean'], 3)} | "
                         f"{_fmt(row['pred_mean'], 3)} |"
                         + (f" {_fmt(row.get('pred_std_mean'), 3)} |" if spread else ""))
    for name, d in diagnostics.items():
        if "error_z2_k1" in d:
            lines.append(f"\nThe variance head along the {name} trajectories, one step ahead: the squared force "
                         f"error in predicted variances is {d['error_z2_k1']:.2f} on the mean (1: calibrated; "
                         "above: over-confident).")
    lines += distance_markdown(diagnostics)
    for name, d in diagnostics.items():
        if "contact_k1" in d:
            c = d["contact_k1"]
            lines.append(f"\nContact one step ahead (> 0.05 N) along the {name} trajectories: precision "
                         f"{c['precision']:.2f}, recall {c['recall']:.2f}; "
                         f"{c['onsets_predicted']} of {c['onsets']} onsets predicted.")
    return lines


def distance_markdown(diagnostics: dict) -> list[str]:
    """The distance head one step ahead along each controller's trajectories, where the report has it."""
    shown = {name: d["distance_k1"] for name, d in diagnostics.items() if "distance_k1" in d}
    if not shown:
        return []
    lines = ["", "The distance head one step ahead: the finger's least distance to the boxes, binned by the measured "
             "(cm), with the correlation and RMSE over all steps:", "",
             "| trajectories of | measured distance | samples | measured mean | predicted mean |",
             "| --- | --- | --- | --- | --- |"]
    for name, d in shown.items():
        for row in d["bins"]:
            cm = [None if v is None else 100 * v for v in (row["true_mean"], row["pred_mean"])]
            lines.append(f"| {name} | {row['bin']} | {row['n']} | {_fmt(cm[0], 2)} | {_fmt(cm[1], 2)} |")
        lines.append(f"| {name} | all (correlation {_fmt(d['corr'], 2)}, RMSE {_fmt(100 * d['rmse_m'], 2)} cm) | "
                     f"{d['n']} | | |")
    return lines


def force_figure(task, records: dict[str, list[dict]], episodes: int = 3) -> Figure:
    shown = sorted({r["episode"] for rs in records.values() for r in rs})[:episodes]
    fig = Figure(figsize=(4.2 * max(1, len(shown)), 3.2), layout="constrained")
    axes = fig.subplots(1, max(1, len(shown)), squeeze=False)[0]
    low, high = task.band()
    for ax, episode in zip(axes, shown):
        for name, rs in records.items():
            for r in rs:
                if r["episode"] == episode:
                    t = np.arange(1, len(r["value"]) + 1) * 0.1
                    ax.plot(t, r["value"], color=COLORS.get(name), label=name + (" ✓" if r["success"] else ""))
        if task.name == "touch":
            ax.axhspan(low, high, color="tab:green", alpha=0.12, label="target band")
            ax.set_ylabel("chosen link's force from the boxes (N)")
        else:
            ax.axhline(high, color="tab:red", lw=1, ls="--", label="force limit")
            ax.set_ylabel("largest link force (N)")
        ax.set_xlabel("time (s)")
        ax.set_title(f"episode {episode}")
        top = max(ax.get_ylim()[1], 1.5 * high) if task.name == "avoid" else min(ax.get_ylim()[1], 3.0)
        ax.set_ylim(bottom=0, top=top)
        ax.legend(fontsize=7)
    return fig


def error_figure(diagnostics: dict) -> Figure:
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    left, right = fig.subplots(1, 2)
    for name, d in diagnostics.items():
        if not d.get("k"):
            continue
        color = COLORS.get(name)
        left.plot(d["k"], d["rmse"], "-o", color=color, label=f"model, {name}'s trajectories")
        left.plot(d["k"], d["rmse_persistence"], ":", color=color, label=f"persistence, {name}'s")
    left.set_xlabel("steps ahead along the executed actions")
    left.set_ylabel("force RMSE (N)")
    left.legend(fontsize=7)
    rows = [(name, row) for name, d in diagnostics.items() for row in d.get("by_force_k1", []) if row["n"]]
    x = np.arange(len(rows))
    right.bar(x - 0.2, [r["true_mean"] for _, r in rows], 0.4, label="measured", color="tab:gray")
    right.bar(x + 0.2, [r["pred_mean"] for _, r in rows], 0.4, label="predicted (k = 1)", color="tab:blue")
    short = {"free": "free", "below the band": "below", "in the band": "in band", "above the band": "above"}
    right.set_xticks(x, [f"{n}: {short.get(r['bin'], r['bin'])} (n={r['n']})" for n, r in rows], fontsize=6,
                     rotation=40, ha="right")
    right.set_ylabel("mean force (N)")
    right.legend(fontsize=7)
    fig.suptitle("the learned model along executed trajectories")
    return fig


def write(out: Path, task, meta: dict, records: dict[str, list[dict]], diagnostics: dict) -> dict:
    out = output_folder(out)
    summary = {name: summarise(rs) for name, rs in records.items()}
    goals = targets(records, summary)
    results = {**meta, "summary": summary, "targets": goals, "diagnostics": diagnostics, "episodes": records}
    write_text(out / "results.json", json.dumps(results, indent=1) + "\n")
    write_text(out / "report.md", markdown(task.name, meta, summary, goals, diagnostics))
    save_figure(force_figure(task, records), out / "force_over_time.png", dpi=110)
    if diagnostics:
        save_figure(error_figure(diagnostics), out / "model_error.png", dpi=110)
    return results
