"""`vtp compare`: finished runs side by side, as an ablation table (what differed, the val and test figures).

    vtp compare runs/proprio/version_0 runs/proprio/version_1 ... [--seeds] [--out docs/results/ablation]

Each run is a `vtp fit` log folder (``version_N``: config.yaml, the TensorBoard events, test_metrics.json
when it was tested). The table shows the settings that differ between the runs, the epochs run, the epoch
of lowest val/loss and the val RMSEs there (read from the TensorBoard events), and the test RMSEs; proprio's
also per unit group (``rmse_proprio_rad``, ...: vtp.model.metrics) where the runs logged them.
``--seeds``: one row per setting, over the runs that differ only in ``seed_everything``: their count and
each figure's mean ± standard deviation (ddof 1).
"""

from __future__ import annotations

import json
import re
import statistics
from pathlib import Path

from vtp.core.cases import case_name
from vtp.core.config import read_run_config
from vtp.core.filenames import TEST_METRICS
from vtp.model.checkpoint import FLAT_HEADS, FLAT_NETWORK
from vtp.model.metrics import unit_rmse_keys

VAL = ("val/loss", "val/rmse_proprio", "val/rmse_force")
TEST = ("test/rmse_proprio", "test/rmse_force", "test/force_rmse_object_onset", "test/contact_auroc_onset",
        "test/rmse_flow", "test/rmse_object_distance")
SEED = "seed_everything"
IGNORED = ("trainer.logger", "trainer.callbacks", "checkpoint", "ckpt_path", "config")  # where, not what
MODEL_ARGS = "model.init_args."


def flatten(tree: dict, prefix: str = "") -> dict[str, object]:
    out = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = json.dumps(value) if isinstance(value, list) else value
    return out


def _short(key: str) -> str:
    return key.replace("model.init_args.", "").replace("data.init_args.", "data.").replace("trainer.", "")


def with_unit_groups(figures: tuple[str, ...], keys, stage: str) -> list[str]:
    """``figures`` with proprio's unit-group RMSEs among ``keys`` (of ``stage``: val, test) after its pooled one,
    in the order of their names (test_metrics.json's)."""
    groups = sorted(key for key, _ in unit_rmse_keys(keys, prefix=f"{stage}/"))
    pooled = f"{stage}/rmse_proprio"
    if pooled not in figures:
        return [*figures, *groups]
    at = figures.index(pooled) + 1
    return [*figures[:at], *groups, *figures[at:]]


def val_curve(run: Path) -> dict[str, list[float]]:
    """Per VAL tag and unit-group RMSE, its value at each epoch (TensorBoard events of the run)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = sorted(run.glob("events.out.tfevents.*"))
    if not events:
        return {}
    curves: dict[str, list[float]] = {}
    for path in events:  # a resumed run writes a second file
        acc = EventAccumulator(str(path), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in with_unit_groups(VAL, acc.Tags()["scalars"], "val"):
            if tag in acc.Tags()["scalars"]:
                curves.setdefault(tag, []).extend(e.value for e in acc.Scalars(tag))
    return curves


def run_config(run: Path) -> dict[str, object]:
    """The run's config.yaml, flattened to dotted keys, less the keys that say where rather than what; the
    network's settings of a run written before they were one block (vtp.model.checkpoint.FLAT_NETWORK) under the
    keys they have now (``model.init_args.network.latent_dim``), so that old and new runs compare."""
    return {current_key(k): v for k, v in flatten(read_run_config(run)).items() if not k.startswith(IGNORED)}


def current_key(key: str) -> str:
    """A flattened config key as this vtp spells it: ``model.init_args.latent_dim`` is
    ``model.init_args.network.latent_dim``, a head's weight ``model.init_args.network.heads.contact_weight``."""
    name = key.removeprefix(MODEL_ARGS)
    if name in FLAT_NETWORK:
        return f"{MODEL_ARGS}network.{name}"
    if name in FLAT_HEADS:
        return f"{MODEL_ARGS}network.heads.{name}"
    return key


def test_figures(run: Path) -> dict[str, float]:
    """The TEST figures and unit-group RMSEs of the run's test_metrics.json ({} when it was not tested)."""
    test_path = run / TEST_METRICS
    test = json.loads(test_path.read_text()) if test_path.is_file() else {}
    return {k: test[k] for k in with_unit_groups(TEST, test, "test") if k in test}


def describe(run: Path) -> dict:
    config = run_config(run)
    curves = val_curve(run)
    losses = curves.get("val/loss", [])
    best = min(range(len(losses)), key=losses.__getitem__) if losses else None
    return {"run": str(run), "config": config, "epochs": len(losses), "best_epoch": best,
            "val": {tag: values[best] for tag, values in curves.items() if best is not None and len(values) > best},
            "test": test_figures(run)}


def _differing(rows: list[dict]) -> list[str]:
    """The config keys whose value is not the same in every row (a row without the key counts as None)."""
    keys = sorted({k for r in rows for k in r["config"]})
    return [k for k in keys if len({json.dumps(r["config"].get(k), default=str) for r in rows}) > 1]


def _figures(rows: list[dict]) -> tuple[list[str], list[str]]:
    """The val columns (every VAL figure, and the unit groups some row has) and the test ones some row has."""
    vals = with_unit_groups(VAL, {k for r in rows for k in r["val"]}, "val")
    tests = with_unit_groups(TEST, {k for r in rows for k in r["test"]}, "test")
    return vals, [k for k in tests if any(k in r["test"] for r in rows)]


def table(rows: list[dict]) -> str:
    differing = _differing(rows)
    vals, tests = _figures(rows)
    head = ["run", *map(_short, differing), "epochs", "best epoch", *vals, *tests]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rows:
        cells = [Path(r["run"]).parent.name if Path(r["run"]).name.startswith("version_") else Path(r["run"]).name,
                 *[str(r["config"].get(k, "–")) for k in differing], str(r["epochs"]),
                 "–" if r["best_epoch"] is None else str(r["best_epoch"] + 1),
                 *[f"{r['val'][t]:.4f}" if t in r["val"] else "–" for t in vals],
                 *[f"{r['test'][t]:.4f}" if t in r["test"] else "–" for t in tests]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def by_seed(rows: list[dict]) -> list[dict]:
    """The runs grouped by their config less the seed, in the order first met: per group its runs, seeds and,
    per figure, the list of values (a run without the figure adds none)."""
    groups: dict[str, dict] = {}
    for r in rows:
        config = {k: v for k, v in r["config"].items() if k != SEED}
        group = groups.setdefault(json.dumps(config, sort_keys=True, default=str),
                                  {"config": config, "runs": [], "seeds": [], "epochs": [], "val": {}, "test": {}})
        group["runs"].append(r["run"])
        group["seeds"].append(r["config"].get(SEED))
        group["epochs"].append(r["epochs"])
        for part in ("val", "test"):
            for k, v in r[part].items():
                group[part].setdefault(k, []).append(v)
    return list(groups.values())


def _mean_std(values: list[float] | None) -> str:
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.4f}"
    return f"{statistics.mean(values):.4f} ± {statistics.stdev(values):.4f}"


def _setting_name(run: Path, seed, config: dict) -> str:
    """The run's name (runs/NAME/version_N) less a trailing ``_s{seed}``: the setting's, not the seed's. A sweep's
    trial folder (trial_NNNN) names the trial, not the setting: its case (vtp.core.cases.case_name) goes first."""
    name = run.parent.name if run.name.startswith("version_") else run.name
    inputs, outputs = config.get(f"{MODEL_ARGS}network.inputs"), config.get(f"{MODEL_ARGS}network.outputs")
    if re.fullmatch(r"trial_\d+", name) and inputs and outputs:
        return f"{case_name(json.loads(inputs), json.loads(outputs))} ({name})"
    return name.removesuffix(f"_s{seed}") or name


def seed_table(groups: list[dict]) -> str:
    differing = _differing(groups)
    vals, tests = _figures(groups)
    head = ["run", *map(_short, differing), "seeds", *vals, *tests]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for g in groups:
        cells = [_setting_name(Path(g["runs"][0]), g["seeds"][0], g["config"]),
                 *[str(g["config"].get(k, "–")) for k in differing], str(len(g["runs"])),
                 *[_mean_std(g["val"].get(t)) for t in vals], *[_mean_std(g["test"].get(t)) for t in tests]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
