"""Feature importance: how much each input feature group matters for each output (paper: input-to-output dependencies).

Groups (named by the model's layout, vtp.core.layout): each proprioceptive channel (for our finger each finger
joint, then q1, q2, q3), the image as one group, the force input as one group, each action component. Columns:
each force sensor's prediction (a link's, for our finger), the force of all of them, proprioception and flow
(those the model outputs). Two measures, both on the mean-latent path:

- permutation importance: the increase in RMSE (physical units) when the group is shuffled across the
  samples of the split (seeded, averaged over repeats);
- gradient x input: the mean over samples of |sum_{i in group} dy/dx_i * x_i|, with x standardised
  (so x = 0 is the data mean, and the sum is the group's first-order contribution to y relative to it),
  computed exactly as a forward-mode directional derivative; y in physical units: a link's force (N);
  for proprioception the mean over its channels; for flow the mean predicted flow magnitude (px).
  "force (all)" is the mean over links.

A group of a modality the model does not take as input gets exactly zero under both (its values are
shuffled too, but no code path reads them); ``visible`` says which groups the model sees.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor
from torch.func import jvp
from tqdm import tqdm

from vtp.analysis.latent import jsonable
from vtp.analysis.split_data import Probe, SplitData, chunks, physical, predict, residual_state, rmse, targets
from vtp.core.layout import Layout
from vtp.core.modalities import INPUT_MODALITIES, MODALITIES, OUTPUT_MODALITIES, units
from vtp.model.cvae import PerceptionCVAE

FLOW_EPS = 1e-12


class Group(NamedTuple):
    name: str
    modality: str  # batch key: proprio, vision, force or action
    channels: tuple[int, ...] | None  # None: the whole modality


class Column(NamedTuple):
    name: str
    modality: str
    channels: tuple[int, ...] | None


def feature_groups(layout: Layout) -> list[Group]:
    """The same groups for every model of a robot (a modality the model does not see scores zero): each channel
    of proprioception and of the action, and each other sensor whole (the camera first), where the robot has it;
    derived inputs (velocity) are their source's."""
    whole = sorted((s for s in MODALITIES.values() if s.input and not s.required and s.derive is None
                    and s.name in layout.dims), key=lambda s: not s.image)
    groups = [Group(name, "proprio", (i,)) for i, name in enumerate(layout.channel_names("proprio"))]
    groups += [Group(s.name, s.name, None) for s in whole]
    groups += [Group(name, "action", (i,)) for i, name in enumerate(layout.channel_names("action"))]
    return groups


def seen(group: Group, inputs: Sequence[str]) -> bool:
    """Whether a model of ``inputs`` reads the group: its modality is one of them, or is no input modality at
    all but the action that conditions every model."""
    return group.modality in inputs or group.modality not in INPUT_MODALITIES


def scored_outputs(outputs: Sequence[str]) -> list[str]:
    """``outputs`` in the order importance scores them: the contact sensors' (force), the other vectors', the
    images' (flow)."""
    return sorted(outputs, key=lambda m: 0 if MODALITIES[m].contact else 2 if MODALITIES[m].image else 1)


def whole_column(m: str) -> str:
    """The name of the column that scores output ``m`` whole: a contact sensor's all links (``force (all)``), any
    other's its name."""
    return f"{m} (all)" if MODALITIES[m].contact else m


def output_columns(outputs: Sequence[str], layout: Layout) -> list[Column]:
    """The outputs' columns: each link of a contact sensor and all its links, then each other output whole."""
    cols: list[Column] = []
    for m in scored_outputs(outputs):
        if MODALITIES[m].contact:
            cols += [Column(name, m, (i,)) for i, name in enumerate(layout.channel_names(m))]
        cols.append(Column(whole_column(m), m, None))
    return cols


def whole_columns(numbers: dict) -> list[str]:
    """The columns of ``feature_importance``'s numbers that score an output whole, in their order."""
    return [whole_column(m) for m in scored_outputs(numbers["outputs"])]


def _column_rmse(pred: dict[str, Tensor], true: dict[str, Tensor], columns: Sequence[Column]) -> np.ndarray:
    out = []
    for c in columns:
        p, t = pred[c.modality], true[c.modality]
        if c.channels is not None:
            p, t = p[:, list(c.channels)], t[:, list(c.channels)]
        out.append(rmse(p, t))
    return np.array(out)


def _permuted(x: Tensor, perm: np.ndarray, channels: tuple[int, ...] | None) -> Tensor:
    idx = torch.as_tensor(perm, dtype=torch.long)
    if channels is None:
        return x[idx]
    x = x.clone()
    ch = list(channels)
    x[:, ch] = x[idx][:, ch]
    return x


# ----------------------------------------------------------------------------------------- staged forward


@torch.no_grad()
def encoder_codes(cvae: PerceptionCVAE, batch, chunk: int = 256,
                  modalities: Sequence[str] | None = None) -> dict[str, Tensor]:
    """Each input modality's code [N, code_dim] (what PerceptionCVAE.encode concatenates)."""
    modalities = cvae.inputs if modalities is None else modalities
    n = len(batch[modalities[0]])
    return {m: torch.cat([cvae.encoders[m](batch[m][s]) for s in chunks(n, chunk)]) for m in modalities}


@torch.no_grad()
def predict_from_codes(cvae: PerceptionCVAE, codes: dict[str, Tensor], batch, chunk: int = 256) -> dict[str, Tensor]:
    """Mean-latent predictions from per-modality codes: the rest of PerceptionCVAE.forward(sample=False)
    (``batch``: the action, and the states at t that residual outputs are added to)."""
    parts = []
    action, state = batch["action"], residual_state(cvae, batch)
    for s in chunks(len(action), chunk):
        mu, _ = cvae.fusion(torch.cat([codes[m][s] for m in cvae.inputs], dim=-1)).chunk(2, dim=-1)
        parts.append(cvae.decode(cvae.condition(mu, action[s]), {m: v[s] for m, v in state.items()}))
    return {m: torch.cat([p[m] for p in parts]) for m in cvae.outputs}


# ----------------------------------------------------------------------------------------- permutation


def permutation_importance(module, data: SplitData, seed: int = 0, n_repeats: int = 2, chunk: int = 256,
                           cache_codes: bool = True, progress: bool = True) -> dict:
    """{"baseline_rmse": {column: v}, "importance": {group: {column: increase in RMSE}}, ...}.

    Each group and repeat has its own permutation, seeded by (seed, group index, repeat): the result of
    a group does not depend on which other groups ran. ``cache_codes``: encode each modality once and
    re-run only the encoder of the permuted modality (shuffling a whole modality shuffles its codes);
    False runs the whole model on every permuted batch (slower, the same numbers up to float rounding).
    """
    cvae, norm = module.model, module.normalization()
    groups, columns = feature_groups(module.layout), output_columns(cvae.outputs, module.layout)
    b, n = data.batch, len(data)
    true = targets(norm, b, cvae.outputs)
    codes = encoder_codes(cvae, b, chunk) if cache_codes else None

    def run(batch: dict[str, Tensor], changed: str | None) -> dict[str, Tensor]:
        if not cache_codes:
            return predict(cvae, batch, chunk)
        cur = dict(codes)
        if changed in cvae.inputs:
            cur[changed] = encoder_codes(cvae, batch, chunk, [changed])[changed]
        return predict_from_codes(cvae, cur, batch, chunk)

    base = _column_rmse(physical(norm, run(b, None)), true, columns)
    importance = {}
    with tqdm(total=len(groups) * n_repeats, desc="F permutation", disable=not progress, leave=False) as bar:
        for gi, g in enumerate(groups):
            deltas = []
            for r in range(n_repeats):
                bar.update()
                if g.modality not in b:  # not even loaded: nothing can read it
                    deltas.append(np.zeros(len(columns)))
                    continue
                perm = np.random.default_rng([seed, gi, r]).permutation(n)
                if cache_codes and g.modality in cvae.inputs and g.channels is None:
                    cur = dict(codes)
                    cur[g.modality] = codes[g.modality][torch.as_tensor(perm)]
                    pred = predict_from_codes(cvae, cur, {**b, g.modality: b[g.modality][torch.as_tensor(perm)]}, chunk)
                else:
                    pred = run({**b, g.modality: _permuted(b[g.modality], perm, g.channels)}, g.modality)
                deltas.append(_column_rmse(physical(norm, pred), true, columns) - base)
            importance[g.name] = dict(zip([c.name for c in columns], np.mean(deltas, axis=0).tolist()))
    return {"baseline_rmse": dict(zip([c.name for c in columns], base.tolist())), "importance": importance,
            "n_repeats": n_repeats, "n_inputs": n, "seed": seed}


# ----------------------------------------------------------------------------------------- gradient x input


def _scalar_index(outputs: Sequence[str], layout: Layout) -> dict[str, list[int]]:
    """Per column name, which of the output scalars of `_scalars` it averages."""
    where, offset = {}, 0
    for m in scored_outputs(outputs):
        n = 1 if MODALITIES[m].image else len(layout.channel_names(m))
        if MODALITIES[m].contact:
            where.update({name: [offset + i] for i, name in enumerate(layout.channel_names(m))})
        where[whole_column(m)] = list(range(offset, offset + n))
        offset += n
    return where


def _scalars(norm, outputs: Sequence[str], preds: dict[str, Tensor]) -> dict[str, Tensor]:
    """Per output modality, [B, S_m] scalars in physical units: a vector's channels (force per link, proprio per
    channel), an image's mean magnitude over its channels (flow's); in the order of `_scalar_index`."""
    phys = physical(norm, preds)
    return {m: torch.sqrt(phys[m].square().sum(dim=1) + FLOW_EPS).mean(dim=(1, 2))[:, None]
            if MODALITIES[m].image else phys[m] for m in scored_outputs(outputs)}


def _group_direction(x: Tensor, channels: tuple[int, ...] | None) -> Tensor:
    """x_G: x on the group's channels, zero elsewhere."""
    if channels is None:
        return x
    t = torch.zeros_like(x)
    t[:, list(channels)] = x[:, list(channels)]
    return t


def gradient_importance(module, data: SplitData, max_samples: int | None = None, chunk: int = 128,
                        progress: bool = True) -> dict:
    """{"importance": {group: {column: mean over samples of |sum_{i in G} dy/dx_i * x_i|}}, ...}.

    Reverse mode gives dy/dx for the vector inputs (proprio, force, action) and dy/d(code) for the image,
    one batched backward pass per output modality; the image's group sum is then
    dy/d(code) . (d code/dx . x), the encoder's Jacobian-vector product along the image itself (forward
    mode, once per batch), so the CNN is never run backwards once per output. For a one-feature group the
    value is |grad x input|; for the image, its first-order contribution as a whole. Columns average the
    |.| of their scalars (a link; the proprioceptive channels; the mean flow magnitude).
    """
    cvae, norm = module.model, module.normalization()
    groups = feature_groups(module.layout)
    visible = [g for g in groups if seen(g, cvae.inputs)]
    images = [m for m in cvae.inputs if MODALITIES[m].image]
    n = len(data) if max_samples is None else min(max_samples, len(data))
    where = _scalar_index(cvae.outputs, module.layout)
    n_scalars = max(max(idx) for idx in where.values()) + 1
    total = {g.name: torch.zeros(n_scalars, dtype=torch.float64) for g in groups}  # unseen groups stay exactly 0
    slices = chunks(n, chunk)
    for sl in tqdm(slices, desc="F gradient", disable=not progress, leave=False):
        b = data.take(sl)
        rows = len(b["action"])
        direction = {}
        for m in images:  # an image's code and its derivative along the image itself
            with torch.no_grad(), cvae.encoders[m].channels_first() as encoder:
                direction[m] = jvp(encoder, (b[m],), (b[m],))
        # leaves: the images' codes, the raw vector inputs and the action
        leaves = {m: (direction[m][0] if m in images else b[m]).detach().clone().requires_grad_(True)
                  for m in cvae.inputs}
        leaves["action"] = b["action"].clone().requires_grad_(True)
        with torch.enable_grad():
            codes = [leaves[m] if m in images else cvae.encoders[m](leaves[m]) for m in cvae.inputs]
            mu, _ = cvae.fusion(torch.cat(codes, dim=-1)).chunk(2, dim=-1)
            # residual outputs add the state at t back: through the leaf, so that its direct path counts too
            state = {m: leaves[m] for m in residual_state(cvae, b)}
            scalars = _scalars(norm, cvae.outputs, cvae.decode(cvae.condition(mu, leaves["action"]), state))
            names = list(leaves)
            grads: dict[str, list[Tensor]] = {k: [] for k in names}  # leaf -> per output modality [S_m, B, ...]
            for y in scalars.values():
                s_m = y.shape[1]
                eye = torch.eye(s_m, dtype=y.dtype)[:, None, :].expand(s_m, rows, s_m)
                gs = torch.autograd.grad(y, [leaves[k] for k in names], grad_outputs=eye, is_grads_batched=True,
                                         retain_graph=True, allow_unused=True)
                for k, gk in zip(names, gs):
                    grads[k].append(torch.zeros((s_m, *leaves[k].shape)) if gk is None else gk)
        grads = {k: torch.cat(v) for k, v in grads.items()}  # [S, B, ...]
        for g in visible:
            if g.modality in images:  # dy/dcode . (dcode/dx . x)
                contribution = (grads[g.modality] * direction[g.modality][1][None]).sum(dim=-1)
            else:
                x = _group_direction(b[g.modality], g.channels)
                contribution = (grads[g.modality] * x[None]).flatten(2).sum(dim=-1)
            total[g.name] += contribution.abs().double().sum(dim=1)
    importance = {g.name: {col: float((total[g.name][idx] / n).mean()) for col, idx in where.items()} for g in groups}
    return {"importance": importance, "n_inputs": n}


# ----------------------------------------------------------------------------------------- together


def feature_importance(module, data: SplitData, seed: int = 0, n_repeats: int = 2, grad_samples: int | None = None,
                       chunk: int = 256, progress: bool = True) -> Probe:
    from vtp.analysis.generative_plots import importance_figure

    cvae = module.model
    groups, columns = feature_groups(module.layout), output_columns(cvae.outputs, module.layout)
    perm = permutation_importance(module, data, seed, n_repeats, chunk, progress=progress)
    grad = gradient_importance(module, data, grad_samples, min(chunk, 200), progress=progress)
    numbers = {
        "groups": [g.name for g in groups], "group_modality": {g.name: g.modality for g in groups},
        "visible": {g.name: seen(g, cvae.inputs) for g in groups},
        "columns": [c.name for c in columns], "inputs": list(cvae.inputs), "outputs": list(cvae.outputs),
        "units": {m: units(module.layout)[m] for m in scored_outputs(OUTPUT_MODALITIES)},
        "permutation": perm["importance"], "baseline_rmse": perm["baseline_rmse"], "n_repeats": n_repeats,
        "gradient": grad["importance"], "gradient_samples": grad["n_inputs"], "n_inputs": len(data), "seed": seed,
    }
    numbers = jsonable(numbers)
    return Probe("feature_importance", numbers, importance_figure(numbers))


def importance_markdown(numbers: dict, columns: Sequence[str] | None = None, digits: int = 4) -> str:
    """Both measures as one markdown table (rows: groups; per column: permutation | gradient)."""
    columns = list(columns) if columns is not None else numbers["columns"]
    head = ["group"] + [f"{c} perm" for c in columns] + [f"{c} grad" for c in columns]
    rows = ["| " + " | ".join(head) + " |", "| " + " | ".join(["---"] + ["---:"] * (2 * len(columns))) + " |"]
    for g in numbers["groups"]:
        name = g if numbers["visible"][g] else f"{g} (unseen)"
        cells = [f"{numbers['permutation'][g][c]:.{digits}g}" for c in columns]
        cells += [f"{numbers['gradient'][g][c]:.{digits}g}" for c in columns]
        rows.append("| " + " | ".join([name, *cells]) + " |")
    return "\n".join(rows)


def top_groups(numbers: dict, column: str, method: str = "permutation", k: int = 3) -> list[tuple[str, float]]:
    values = numbers[method]
    ranked = sorted(((g, values[g][column]) for g in numbers["groups"]), key=lambda t: -t[1])
    return ranked[:k]
