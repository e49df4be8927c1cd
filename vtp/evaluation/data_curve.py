"""`vtp data-curve`: test RMSE against the number of training samples, for `vtp fit` runs and the baselines.

    vtp data-curve RUN_OR_FOLDER ... [--out docs/results/data_curve]

Each argument is a `vtp fit` run folder (runs/NAME/version_N, or a folder above such runs), a `vtp baselines`
output folder (baselines.json) or a data folder whose baselines.json covers its whole training split. A run
fitted with ``data.train_shards N`` used the first N training shards; the samples they hold come from its
data's dataset.json. A `vtp test` run of a checkpoint fitted on another data folder (of the same scene) counts
the samples it was fitted on, and its row says where ("trained on"): it puts that folder's fits on this folder's
test split. Rows are grouped by data folder (each has its own test split), then by case; runs that differ only
in the seed give a mean and a spread, and each model measured at two sizes or more the change a
doubling of the data buys (each figure's least-squares slope against log2 of the samples). Writes
data_curve.md, data_curve.json ({"curves", "per_doubling"}) and data_curve.png (force and proprioception
RMSE, the force at object onsets and the onset AUROC against training samples, log2 axis, a panel row per
data folder). Proprioception's RMSE is one figure per unit group of the robot's channels (``rmse_proprio_rad``,
..., vtp.model.metrics), the pooled one only for runs and baselines written before vtp reported the groups.
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path

from vtp.core.cases import case_name
from vtp.core.config import ConfigError, read_run_config
from vtp.core.filenames import BASELINES as BASELINES_FILE
from vtp.core.filenames import RUN_CONFIG, TEST_METRICS
from vtp.core.files import save_figure
from vtp.core.layout import unit_group_name
from vtp.data.integrity import read_manifest
from vtp.evaluation.rollout_metrics import curve_tables, rollout_keys
from vtp.evaluation.run_comparison import SEED, run_config, test_figures
from vtp.model.checkpoint import CheckpointError, read_checkpoint
from vtp.model.metrics import unit_rmse_keys

BASELINES = {"mlp": "MLP (proprio, action)", "mlp_velocity": "MLP (proprio, velocity, action)",
             "privileged_mlp_velocity": "privileged MLP (+ velocity, box state)",
             "hgb_blind_velocity": "HGB contact (proprio, velocity, action)",
             "hgb_privileged_velocity": "HGB contact (+ box state)"}
# (tag in test_metrics.json, metric in baselines.json, label); proprio's pooled figure gives way to its unit groups'
FIGURES = (("test/rmse_force", "rmse_force", "next-force RMSE (N)"),
           ("test/rmse_proprio", "rmse_proprio", "next-proprio RMSE (pooled over its units)"),
           ("test/force_rmse_object_onset", "force_rmse_object_onset", "force RMSE at object onsets (N)"),
           ("test/contact_auroc_onset", "contact_auroc_onset", "contact-onset AUROC"))
POOLED = "test/rmse_proprio"
MIRROR = " + mirror"  # the label's suffix of a baseline fitted with the mirror images too
ROOT, SHARDS = "data.init_args.root", "data.init_args.train_shards"
INPUTS, OUTPUTS = "model.init_args.network.inputs", "model.init_args.network.outputs"


class CurveError(ValueError):
    pass


def figures(tests: list[dict]) -> list[tuple[str, str, str]]:
    """The FIGURES of the curve of ``tests`` (each a row's test figures by tag): proprio's pooled RMSE replaced by
    one figure per unit group the rows hold, in the order of their names, and kept only where some row holds
    the pooled one alone."""
    groups = sorted(dict(unit_rmse_keys({tag for t in tests for tag in t}, prefix="test/")).items())
    proprio = [(tag, tag.removeprefix("test/"),
                f"next-{unit_group_name('proprio', unit)} RMSE ({unit})")
               for tag, unit in groups]
    alone = any(POOLED in t and not any(tag in t for tag, _ in groups) for t in tests)
    out = []
    for figure in FIGURES:
        if figure[0] == POOLED:
            out += proprio + ([figure] if alone or not proprio else [])
        else:
            out.append(figure)
    return out


def train_samples(root: Path, shards: int | None) -> int:
    """The training samples in the first ``shards`` training shards of ``root`` (None: all), from its dataset.json."""
    sizes = read_manifest(root)["splits"]["train"]["shard_sizes"]
    return sum(sizes if shards is None else sizes[:shards])


def _run_config(run: Path) -> dict:
    """The run's config.yaml as run_comparison flattens it; CurveError where it is not whole: unreadable, or
    without the data folder and the model's inputs and outputs that every `vtp fit` config names (a file cut
    short)."""
    path = run / RUN_CONFIG
    try:
        config = run_config(run)
    except ConfigError as err:
        raise CurveError(f"{err}: restore {path}, or leave {run} out") from None
    missing = [key for key in (ROOT, INPUTS, OUTPUTS) if key not in config]
    if missing:
        raise CurveError(f"{path} names no {', '.join(missing)}: it is cut short or not a `vtp fit` config; "
                         f"restore it, or leave {run} out")
    return config


def _data_of(config: dict) -> tuple[Path, int | None]:
    return Path(config[ROOT]), config.get(SHARDS)


def _fitted_on(run: Path, root: Path) -> tuple[Path, int | None] | None:
    """Where the checkpoint that ``run`` tested was fitted (its data root and training shards, as the checkpoint
    keeps them), if on another folder than ``root``. A run with checkpoints of its own is a fit (perhaps resumed,
    or started from another's weights), and one whose checkpoint is gone cannot say: None."""
    ckpt = None if (run / "checkpoints").is_dir() else read_run_config(run).get("ckpt_path")
    if not ckpt:
        return None
    try:
        saved = read_checkpoint(ckpt).get("datamodule_hyper_parameters") or {}
    except CheckpointError:
        return None
    trained = Path(saved["root"]) if saved.get("root") else None
    if trained is None or trained.resolve() == root.resolve():
        return None
    return trained, saved.get("train_shards")


def _fit_run(run: Path) -> dict:
    config = _run_config(run)
    try:
        test = test_figures(run)
    except json.JSONDecodeError as err:
        raise CurveError(f"{run / TEST_METRICS} is not valid JSON ({err}): test the run again (`vtp test`), or "
                         f"leave {run} out") from None
    if not test:
        raise CurveError(f"{run} has no test_metrics.json: fit it with --test_after_fit true (or `vtp test`)")
    every = json.loads((run / TEST_METRICS).read_text())
    test.update({k: every[k] for k in rollout_keys(every, "test/")})  # the k-step figures, for their own tables
    root, shards = _data_of(config)
    fitted = _fitted_on(run, root)
    trained, shards = fitted or (root, shards)  # a checkpoint of another folder tested here: the samples it saw
    inputs, outputs = (json.loads(config[k]) for k in (INPUTS, OUTPUTS))
    return {"data": str(root), "model": f"vtp {case_name(inputs, outputs)}", "n_train": train_samples(trained, shards),
            "trained_on": str(trained) if fitted else None, "seed": config.get(SEED), "run": str(run), "test": test}


def _baseline_rows(path: Path) -> list[dict]:
    try:
        result = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise CurveError(f"{path} is not valid JSON ({err}): run `vtp baselines` again, or leave it out") from None
    rows, augmented = [], MIRROR if result.get("mirror") else ""  # fitted with the mirror images too
    for name, label in BASELINES.items():
        metrics = result["models"].get(name, {}).get("metrics")
        if metrics:
            n_train = result["n_train"] // (2 if augmented else 1)  # the samples, not their images
            wanted = {k for _, k, _ in FIGURES} | {k for k, _ in unit_rmse_keys(metrics)} | {*rollout_keys(metrics)}
            rows.append({"data": result["data"], "model": label + augmented, "n_train": n_train, "trained_on": None,
                         "seed": result["seed"],
                         "run": str(path), "test": {f"test/{k}": v for k, v in metrics.items() if k in wanted}})
    return rows


def collect(paths: list[str]) -> list[dict]:
    rows = []
    for arg in paths:
        path = Path(arg)
        baselines = path / BASELINES_FILE
        if baselines.is_file():
            rows += _baseline_rows(baselines)
        if (path / RUN_CONFIG).is_file():
            runs = [path]
        elif path.is_dir():  # a folder above runs: each tested run under it
            runs = sorted({p.parent for p in path.rglob(RUN_CONFIG) if (p.parent / TEST_METRICS).is_file()})
        else:
            runs = []
        if path.is_dir() and not baselines.is_file():  # and the baselines under it (`make data-curve`'s baselines-N)
            for found in sorted(path.glob(f"*/{BASELINES_FILE}")):
                rows += _baseline_rows(found)
                baselines = found
        if not runs and not baselines.is_file():
            raise CurveError(f"{arg}: neither a tested `vtp fit` run (config.yaml, test_metrics.json) nor a folder "
                             "holding baselines.json")
        rows += [_fit_run(r) for r in runs]
    return rows


def curves(rows: list[dict]) -> list[dict]:
    """Per (data, model, training samples, the data it was fitted on): the seeds' mean and std of each figure."""
    groups: dict[tuple, dict] = {}
    shown = figures([r["test"] for r in rows])
    for r in rows:
        g = groups.setdefault((r["data"], r["model"], r["n_train"], r["trained_on"] or ""),
                              {"data": r["data"], "model": r["model"], "n_train": r["n_train"],
                               "trained_on": r["trained_on"], "runs": [], "values": {}})
        g["runs"].append(r["run"])
        for tag in [*(t for t, _, _ in shown), *rollout_keys(r["test"], "test/")]:
            if tag in r["test"]:
                g["values"].setdefault(tag, []).append(r["test"][tag])
    out = []
    for g in groups.values():
        g["mean"] = {t: statistics.mean(v) for t, v in g["values"].items()}
        g["std"] = {t: statistics.stdev(v) if len(v) > 1 else None for t, v in g["values"].items()}
        out.append(g)
    return sorted(out, key=lambda g: (g["data"], g["model"], g["n_train"], g["trained_on"] or ""))


def per_doubling(groups: list[dict]) -> list[dict]:
    """Per (data, model) measured at two sizes or more: each figure's least-squares slope against log2 of the
    training samples, the change one doubling of the data buys, absolute and relative to the largest size's."""
    out, shown = [], figures([g["mean"] for g in groups])
    for key in dict.fromkeys((g["data"], g["model"]) for g in groups):
        mine = [g for g in groups if (g["data"], g["model"]) == key]
        slopes = {}
        for tag, _, _ in shown:
            pts = [(math.log2(g["n_train"]), g["mean"][tag]) for g in mine if tag in g["mean"]]
            if len(pts) < 2:
                continue
            slope = statistics.linear_regression(*zip(*pts)).slope
            slopes[tag] = {"slope": slope, "relative": slope / max(pts)[1]}
        if slopes:
            out.append({"data": key[0], "model": key[1], "n_train": sorted(g["n_train"] for g in mine),
                        "per_doubling": slopes})
    return out


def _cell(g: dict, tag: str) -> str:
    if tag not in g["mean"]:
        return "–"
    std = g["std"][tag]
    return f"{g['mean'][tag]:.4f}" + (f" ± {std:.4f}" if std is not None else "")


def _slope_cell(slopes: dict, tag: str) -> str:
    if tag not in slopes:
        return "–"
    return f"{slopes[tag]['slope']:+.4f} ({100 * slopes[tag]['relative']:+.1f}%)"


def markdown(groups: list[dict], slopes: list[dict]) -> str:
    shown = figures([g["mean"] for g in groups])
    lines = ["# Test RMSE against training samples", "",
             "Each data folder's own test split; a vtp row's seeds give mean ± std (ddof 1). `vtp data-curve`.", ""]
    for data in dict.fromkeys(g["data"] for g in groups):
        mine = [g for g in groups if g["data"] == data]
        elsewhere = any(g["trained_on"] for g in mine)  # a column saying where, only where some were fitted elsewhere
        head = ["model", "training samples", *(["trained on"] if elsewhere else []), "runs", *(f[2] for f in shown)]
        lines += [f"## {data}", "", "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for g in mine:
            where = [g["trained_on"] or data] if elsewhere else []
            cells = [g["model"], str(g["n_train"]), *where, str(len(g["runs"])),
                     *(_cell(g, tag) for tag, _, _ in shown)]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        lines += curve_tables(mine)
        mine = [s for s in slopes if s["data"] == data]
        if mine:
            lines += ["What one doubling of the training samples buys: each figure's least-squares slope against "
                      "log2 of the samples, and in brackets relative to its value at the largest size.", "",
                      "| model | training samples | " + " | ".join(f[2] for f in shown) + " |",
                      "| --- | --- |" + " --- |" * len(shown)]
            for s in mine:
                sizes = f"{_thousands(s['n_train'][0])}–{_thousands(s['n_train'][-1])}"
                cells = [s["model"], sizes, *(_slope_cell(s["per_doubling"], t) for t, _, _ in shown)]
                lines.append("| " + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines)


def _thousands(n: int) -> str:
    return f"{n / 1000:g}k" if n >= 1000 else str(n)


def plot(groups: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    datas = list(dict.fromkeys(g["data"] for g in groups))
    plain = dict.fromkeys(g["model"].removesuffix(MIRROR) for g in groups)  # a baseline + mirror in its plain colour
    colour = {m: plt.cm.tab10(i % 10) for i, m in enumerate(plain)}  # the same in every panel
    models_in_order = list(dict.fromkeys(g["model"] for g in groups))
    shown = figures([g["mean"] for g in groups])
    fig, axes = plt.subplots(len(datas), len(shown), figsize=(5 * len(shown), 3.8 * len(datas)), squeeze=False)
    for row, data in zip(axes, datas):
        mine = [g for g in groups if g["data"] == data]
        models = [m for m in models_in_order if any(g["model"] == m for g in mine)]
        for ax, (tag, _, label) in zip(row, shown):
            for model in models:
                pts = [g for g in mine if g["model"] == model and tag in g["mean"]]
                if not pts:
                    continue
                baseline = not model.startswith("vtp ")
                marker = "s" if model.endswith(MIRROR) else "o"  # the same baseline fitted with the mirror images
                ax.errorbar([g["n_train"] for g in pts], [g["mean"][tag] for g in pts],
                            yerr=[g["std"][tag] or 0.0 for g in pts], fmt=marker + ("--" if baseline else "-"),
                            capsize=3, label=model, color=colour[model.removesuffix(MIRROR)])
                elsewhere = [g for g in pts if g["trained_on"]]  # hollow: fitted on another folder, tested here
                ax.plot([g["n_train"] for g in elsewhere], [g["mean"][tag] for g in elsewhere], marker, color="white",
                        markersize=3.5, linestyle="none")
            ax.set_xscale("log", base=2)
            ticks = sorted({g["n_train"] for g in mine})  # the curve's own sizes, as 10k, 20k, ... rather than 2^n
            ax.set_xticks(ticks, [_thousands(n) for n in ticks])
            ax.minorticks_off()
            ax.set_xlabel("training samples")
            ax.set_ylabel(label)
            trained = sorted({g["trained_on"] for g in mine if g["trained_on"]})
            ax.set_title(data + (f" (hollow: fitted on {', '.join(trained)})" if trained else ""), fontsize=9)
            ax.grid(alpha=0.3)
        handles = {h.get_label(): h for ax in row for h in ax.get_legend_handles_labels()[0]}
        row[-1].legend(handles.values(), handles.keys(), fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)
