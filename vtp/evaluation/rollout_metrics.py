"""Open-loop rollouts scored: the metrics of a k-step prediction, named alike for the model and the baselines.

A *window* of k steps is k consecutive samples t, t+1, ..., t+k-1 of one episode. A rollout over it starts
from the true state at t, takes the true actions a_t, ..., a_t+k-1 and feeds each prediction back as the next
step's state; its k-th prediction is of s_t+k. The metrics at k score that last prediction against the true
s_t+k over every window of k steps of the test split (windows overlap: an episode of T samples holds T - k + 1),
with the code the one-step metrics use (vtp.model.metrics, vtp.model.contact_metrics): the force RMSE (N),
proprioception's RMSE per unit group and pooled, and the contact-onset AUROC, whose onsets are those of the
true forces at t+k-1 and t+k. With k = 1 every sample is a window and the figures are the one-step ones.

Names: ``rollout{k}_{metric}`` (``rollout8_rmse_force``, ``rollout8_rmse_proprio_rad``,
``rollout8_contact_auroc_onset``, ``rollout8_n_windows``); `vtp test` prefixes ``test/``. A k for which no
episode holds k consecutive steps has no figures (``no_windows`` says why, in one line).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import torch

from vtp.core.layout import SI_UNITS, Layout, unit_group_name, unit_of_suffix
from vtp.core.modalities import MODALITIES
from vtp.model.contact_metrics import ContactMetrics
from vtp.model.metrics import rmse_by_unit

DEFAULT_STEPS = (1, 2, 4, 8)
NAME = re.compile(r"^(?P<prefix>.*?)rollout(?P<k>\d+)_(?P<metric>.+)$")
# the contact metric a rollout reports: the headline contact figure (docs/concepts/metrics)
CONTACT_METRIC = "contact_auroc_onset"


def rollout_name(k: int, metric: str) -> str:
    """A k-step metric's name, without the stage: ``rollout8_rmse_force``."""
    return f"rollout{k}_{metric}"


def parse_name(key: str) -> tuple[str, int, str] | None:
    """(prefix, k, metric) of a k-step metric's name (``test/rollout8_rmse_force``: ``test/``, 8, ``rmse_force``);
    None for any other name."""
    found = NAME.match(key)
    return None if found is None else (found["prefix"], int(found["k"]), found["metric"])


def rollout_keys(keys: Iterable[str], prefix: str = "") -> list[str]:
    """The k-step metrics among ``keys`` whose stage prefix is ``prefix``, in the order met."""
    return [k for k in keys if (parsed := parse_name(k)) is not None and parsed[0] == prefix]


def check_steps(steps: Iterable[int], option: str = "steps") -> tuple[int, ...]:
    """The rollout lengths ``steps`` sorted and without repeats; ValueError naming ``option`` for one below 1."""
    steps = list(steps)
    bad = [k for k in steps if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1]
    if bad:
        raise ValueError(f"{option} must be whole numbers of steps >= 1, got {bad}")
    return tuple(sorted({int(k) for k in steps}))


def windows(episode: Sequence[int], step: Sequence[int], k: int) -> np.ndarray:
    """[W, k] sample indices of every run of ``k`` consecutive steps within one episode, in the order of their
    first sample; [0, k] where there is none.

    Args:
        episode: each sample's episode.
        step: each sample's step within it.
        k: the run's length, >= 1.
    """
    if k < 1:
        raise ValueError(f"a window holds at least one step, got {k}")
    lookup = {(int(e), int(s)): i for i, (e, s) in enumerate(zip(episode, step))}
    rows = []
    for e, s in zip(episode, step):
        row = [lookup.get((int(e), int(s) + j)) for j in range(k)]
        if None not in row:
            rows.append(row)
    return np.array(rows, dtype=np.int64).reshape(-1, k)


def longest_run(episode: Sequence[int], step: Sequence[int]) -> int:
    """The most consecutive steps any one episode holds (0 without samples)."""
    held, best = {(int(e), int(s)) for e, s in zip(episode, step)}, 0
    for e, s in held:
        if (e, s - 1) not in held:  # a run starts here
            n = 1
            while (e, s + n) in held:
                n += 1
            best = max(best, n)
    return best


def no_windows(steps: Sequence[int], episode: Sequence[int], step: Sequence[int], where: str) -> str:
    """The line that says which rollout lengths ``steps`` have no window in ``where`` and why."""
    listed = ", ".join(map(str, steps))
    return (f"no rollout of k = {listed} steps: no episode of {where} holds that many consecutive steps (the "
            f"longest run: {longest_run(episode, step)} steps, of {len(episode)} samples); those k have no figures")


def local_contact_metrics(force, next_force, pred_next_force=None, score=None, predicted=None) -> dict[str, float]:
    """vtp.model.contact_metrics.contact_metrics of arrays this process holds whole, never gathered across
    processes: a torchmetrics compute under DDP gathers every rank's states, which would wait for the ranks that
    roll nothing out."""
    def tensor(x):
        return None if x is None else x if torch.is_tensor(x) else torch.from_numpy(np.array(x))  # a writable copy

    metrics = ContactMetrics()
    for part in (metrics.rmse, metrics.contact):
        part.distributed_available_fn = lambda: False
    metrics.update(tensor(pred_next_force), tensor(force), tensor(next_force), score=tensor(score),
                   predicted=tensor(predicted))
    return metrics.compute()


def score_step(k: int, layout: Layout, n_windows: int, force=None, next_force=None, pred_next_force=None,
               next_proprio=None, pred_next_proprio=None, contact_score=None, contact=None,
               others: Mapping[str, tuple] | None = None) -> dict[str, float]:
    """The k-step metrics of one rollout length over its windows, in physical units, named ``rollout{k}_*``.

    Args:
        k: the rollout's length.
        layout: the robot's layout (proprio's unit groups).
        n_windows: how many windows the predictions are of.
        force: [W, links] the true force at t+k-1, where each window's last step starts (onsets are judged from
            it); None: no force to score.
        next_force: [W, links] the true force at t+k.
        pred_next_force: [W, links] the rollout's k-th force prediction; None: no force output.
        next_proprio: [W, channels] the true proprioception at t+k.
        pred_next_proprio: [W, channels] the rollout's k-th proprio prediction; None: no proprio output.
        contact_score: [W] a contact classifier's score in place of the predicted largest link force (a contact
            head's probability), with ``contact`` [W] its predicted contact.
        contact: see ``contact_score``.
        others: {modality: (predicted, true)} of other outputs (flow, px), scored by their RMSE alone.

    Returns:
        ``rollout{k}_n_windows`` and each figure the predictions allow.
    """
    def rmse(pred, true) -> float:
        return float(np.sqrt(np.mean((np.asarray(pred, np.float64) - np.asarray(true, np.float64)) ** 2)))

    out = {"n_windows": float(n_windows)}
    if pred_next_proprio is not None:
        out["rmse_proprio"] = rmse(pred_next_proprio, next_proprio)
        out.update(rmse_by_unit(pred_next_proprio, next_proprio, "proprio", layout))
    if pred_next_force is not None:
        out["rmse_force"] = rmse(pred_next_force, next_force)
    for m, (pred, true) in (others or {}).items():
        out[f"rmse_{m}"] = rmse(pred, true)
    if force is not None and (pred_next_force is not None or contact_score is not None):
        contact_figures = local_contact_metrics(force, next_force, pred_next_force, contact_score, contact)
        if CONTACT_METRIC in contact_figures:
            out[CONTACT_METRIC] = contact_figures[CONTACT_METRIC]
    return {rollout_name(k, name): value for name, value in out.items()}


# ----------------------------------------------------------------------------------------- tables

def _families(metrics: Iterable[str]) -> list[tuple[str, str]]:
    """(metric, column label) of the k-step figures ``metrics`` (names less ``rollout{k}_``) hold, in table order:
    force, proprio's unit groups (pooled only where no group is there), other outputs, the onset AUROC."""
    names = set(metrics)
    groups = sorted(((n, unit_of_suffix(n.removeprefix("rmse_proprio_"))) for n in names
                     if n.startswith("rmse_proprio_") and unit_of_suffix(n.removeprefix("rmse_proprio_"))),
                    key=lambda group: SI_UNITS.index(group[1]))  # angles before positions, as the layouts list them
    out = [("rmse_force", "force RMSE (N)")] if "rmse_force" in names else []
    out += [(n, f"{unit_group_name('proprio', u)} RMSE" + ("" if u == "1" else f" ({u})")) for n, u in groups]
    if "rmse_proprio" in names and not groups:
        out.append(("rmse_proprio", "proprio RMSE (pooled)"))
    for n in sorted(names):
        if n.startswith("rmse_") and n not in {"rmse_force", "rmse_proprio"} and not n.startswith("rmse_proprio_"):
            spec = MODALITIES.get(n.removeprefix("rmse_"))
            out.append((n, f"{n.removeprefix('rmse_')} RMSE" + (f" ({spec.unit})" if spec and spec.unit else "")))
    if CONTACT_METRIC in names:
        out.append((CONTACT_METRIC, "onset AUROC"))
    return out


def _by_step(metrics: Mapping[str, float], prefix: str) -> dict[int, dict[str, float]]:
    steps: dict[int, dict[str, float]] = {}
    for key in rollout_keys(metrics, prefix):
        _, k, name = parse_name(key)
        steps.setdefault(k, {})[name] = metrics[key]
    return dict(sorted(steps.items()))


def steps_table(rows: Sequence[tuple[str | None, Mapping[str, float]]], prefix: str = "test/",
                by_k: bool = False) -> str:
    """A markdown table of the k-step figures of each (label, metrics) of ``rows``: a row per label and k (``by_k``:
    the labels' rows of each k together), the label's column left out where every label is None; "" where no
    metrics hold a k-step figure."""
    steps = [(label, _by_step(metrics, prefix)) for label, metrics in rows]
    steps = [(label, by_k) for label, by_k in steps if by_k]
    if not steps:
        return ""
    families = _families({name for _, by_k in steps for row in by_k.values() for name in row})
    labelled = any(label is not None for label, _ in steps)
    head = [*(["model"] if labelled else []), "k", "windows", *(label for _, label in families)]
    cells = [[*([label or ""] if labelled else []), str(k), str(int(row.get("n_windows", 0))),
              *(f"{row[name]:.4f}" if name in row else "–" for name, _ in families)]
             for label, by_step in steps for k, row in by_step.items()]
    if by_k:
        cells.sort(key=lambda row: int(row[1 if labelled else 0]))  # stable: the labels' order kept within a k
    return "\n".join(["| " + " | ".join(head) + " |", "|" + " --- |" * len(head),
                      *("| " + " | ".join(row) + " |" for row in cells)])


def step_table(metrics: Mapping[str, float], prefix: str = "test/", baselines: Mapping | None = None) -> str:
    """The k-step figures among ``metrics``, a row per k, under the line that says what they are: what `vtp test`
    prints; "" where there are none. ``baselines``: baselines.json's content, whose rolled-out baselines' rows
    (vtp.evaluation.baseline_rollouts) then stand beside the model's at each k."""
    mine = {k.removeprefix(prefix): metrics[k] for k in rollout_keys(metrics, prefix)}
    others = [(f"{m['label']} [{m['features']}]", m["metrics"]) for m in (baselines or {}).get("models", {}).values()
              if rollout_keys(m.get("metrics") or {})]
    table = steps_table([("**this model**", mine), *others] if others and mine else [(None, mine)], "", by_k=True)
    if not table:
        return ""
    return "\n".join(["", "open-loop rollouts: the k-th step's error, predictions fed back, the true actions given:",
                      table, ""])


def curve_tables(groups: Sequence[Mapping], prefix: str = "test/") -> list[str]:
    """Markdown lines of the data curve's k-step tables of one data folder's ``groups`` (vtp.evaluation.data_curve's,
    each with ``model``, ``n_train``, ``runs`` and the seeds' ``mean``/``std`` by tag): one table per figure, a
    row per model and size, a column per k; [] where no group holds a k-step figure."""
    steps = sorted({parse_name(tag)[1] for g in groups for tag in rollout_keys(g["mean"], prefix)})
    if not steps:
        return []
    names = {parse_name(tag)[2] for g in groups for tag in rollout_keys(g["mean"], prefix)}
    lines = []
    for name, label in _families(names):
        head = ["model", "training samples", "runs", *(f"k = {k}" for k in steps)]
        lines += [f"Open-loop rollouts, {label} of the k-th step (vtp.evaluation.rollout_metrics):", "",
                  "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for g in groups:
            tags = [f"{prefix}{rollout_name(k, name)}" for k in steps]
            if not any(tag in g["mean"] for tag in tags):
                continue
            cells = [g["model"], str(g["n_train"]), str(len(g["runs"]))]
            for tag in tags:
                std = (g.get("std") or {}).get(tag)
                cells.append("–" if tag not in g["mean"] else
                             f"{g['mean'][tag]:.4f}" + (f" ± {std:.4f}" if std is not None else ""))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return lines
