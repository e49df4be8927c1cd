"""Generative probes of a trained perception model (paper, "Analysis of generative properties", Fig. 5).

The decoders are held fixed and the model is fed manipulated latents or actions:

- A  `sampling_stability`: error of the average of n latent samples from the same encoded distribution.
- B  `action_probes`: the true action replaced by the null action or by random actions.
- C  `synthetic_observations`: white noise added to the encoded latent, the action held.
- D  `synthetic_actions`: one observation held, the action swept over the action space ("what would happen if").
- E  `rollouts`: predictions fed back as the next input for K steps, against persistence and one-step prediction
     (in `vtp.analysis.rollouts`, whose feedback loop the multi-step training loss runs too).

Feature importance lives in `vtp.analysis.importance`, the probes' figures in `vtp.analysis.generative_plots`.
Every probe returns a `Probe`: JSON-ready numbers (python floats and lists, errors in physical units: rad and m
for proprioception, N for force, px for flow) and a matplotlib Figure. The split is held in memory as
standardised tensors (`SplitData`, in `vtp.analysis.split_data` with the model calls the probes share);
predictions are de-normalised with the model's own statistics.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from vtp.analysis.generative_plots import (
    action_probes_figure,
    sampling_stability_figure,
    synthetic_actions_figure,
    synthetic_observations_figure,
)
from vtp.analysis.latent import jsonable
from vtp.analysis.split_data import (
    DEFAULT_N_SAMPLES,
    DEFAULT_SCALES,
    Probe,
    SplitData,
    arm_joints,
    chunks,
    decode,
    default_examples,
    encode,
    input_state,
    model_label,
    physical,
    residual_state,
    rmse,
    targets,
)
from vtp.core.flow_colours import flow_scale
from vtp.core.modalities import units
from vtp.data.normalization import Statistics

# ----------------------------------------------------------------------------------------- A: sampling


@torch.no_grad()
def sampling_stability_numbers(module, data: SplitData, n_samples: Sequence[int] = DEFAULT_N_SAMPLES, seed: int = 0,
                               chunk: int = 256, progress: bool = True, desc: str = "sampling") -> dict:
    """Error of the average of the first n of ``max(n_samples)`` latent samples z ~ N(mu, sigma) per input.

    Per output modality: ``rmse_avg_of_n`` (physical units) for each n, ``rmse_mean_latent`` (z = mu),
    ``rmse_single_draw`` and ``rmse_single_draw_std`` (mean and std over draws of one draw's RMSE) and
    ``spread_std`` (the std across draws of a prediction, root-mean-square over elements).
    The draws are nested (the n=4 average holds the n=2 draws) and seeded.
    """
    cvae, norm = module.model, module.normalization()
    ns = sorted({int(n) for n in n_samples})
    if ns[0] < 1:
        raise ValueError(f"n_samples must be >= 1, got {list(n_samples)}")
    n_max = ns[-1]
    gen = torch.Generator().manual_seed(seed)
    outputs = cvae.outputs
    sse_avg = {m: np.zeros(len(ns)) for m in outputs}
    sse_draw = {m: np.zeros(n_max) for m in outputs}
    sse_mean = dict.fromkeys(outputs, 0.0)
    var_sum = dict.fromkeys(outputs, 0.0)
    count = dict.fromkeys(outputs, 0)
    sigma_sum, sigma_count = 0.0, 0
    slices = chunks(len(data), chunk)
    with tqdm(total=len(slices) * n_max, desc=desc, disable=not progress, leave=False) as bar:
        for sl in slices:
            b = data.take(sl)
            mu, logvar = cvae.encode(b)
            std = torch.exp(0.5 * logvar)
            sigma_sum, sigma_count = sigma_sum + float(std.double().sum()), sigma_count + std.numel()
            true = {m: t.double() for m, t in targets(norm, b, outputs).items()}
            clean = physical(norm, cvae.decode(cvae.condition(mu, b["action"]), b))
            s1 = {m: torch.zeros_like(true[m]) for m in outputs}
            s2 = {m: torch.zeros_like(true[m]) for m in outputs}
            for m in outputs:
                sse_mean[m] += float(torch.square(clean[m].double() - true[m]).sum())
                count[m] += true[m].numel()
            for j in range(n_max):
                eps = torch.randn(mu.shape, generator=gen)
                pred = physical(norm, cvae.decode(cvae.condition(mu + eps * std, b["action"]), b))
                for m in outputs:
                    p = pred[m].double()
                    s1[m] += p
                    s2[m] += p * p
                    sse_draw[m][j] += float(torch.square(p - true[m]).sum())
                    if j + 1 in ns:
                        sse_avg[m][ns.index(j + 1)] += float(torch.square(s1[m] / (j + 1) - true[m]).sum())
                bar.update()
            if n_max > 1:
                for m in outputs:
                    var = (s2[m] - s1[m] ** 2 / n_max) / (n_max - 1)
                    var_sum[m] += float(var.clamp_min(0).sum())
    result = {"label": model_label(module), "latent_dim": int(module.network.latent_dim), "n_samples": ns,
              "n_inputs": len(data), "seed": seed, "posterior_std_mean": sigma_sum / sigma_count, "modalities": {}}
    for m in outputs:
        draws = np.sqrt(sse_draw[m] / count[m])
        result["modalities"][m] = {
            "unit": units(module.layout)[m],
            "rmse_mean_latent": math.sqrt(sse_mean[m] / count[m]),
            "rmse_avg_of_n": np.sqrt(sse_avg[m] / count[m]).tolist(),
            "rmse_single_draw": float(draws.mean()),
            "rmse_single_draw_std": float(draws.std()),
            "spread_std": math.sqrt(var_sum[m] / count[m]) if n_max > 1 else 0.0,
        }
    return result


def sampling_stability(models, data: SplitData, n_samples: Sequence[int] = DEFAULT_N_SAMPLES, seed: int = 0,
                       chunk: int = 256, progress: bool = True) -> Probe:
    """Fig. 5A for one model or several (a mapping label -> model, e.g. latent sizes 16/64/128): one curve each."""
    if not isinstance(models, Mapping):
        models = {model_label(models): models}
    per_model = {
        label: sampling_stability_numbers(m, data, n_samples, seed, chunk, progress, desc=f"A sampling ({label})")
        for label, m in models.items()
    }
    return Probe("sampling_stability", jsonable({"models": per_model}), sampling_stability_figure(per_model))


# ----------------------------------------------------------------------------------------- B: actions


def action_conditions(norm: Statistics, action: Tensor, seed: int = 0) -> dict[str, Tensor]:
    """Standardised actions: true; null (zero in physical units, normalised); shuffled across the split
    (the data's action distribution); Gaussian with the data's mean and std (standard normal once standardised)."""
    gen = torch.Generator().manual_seed(seed)
    null = norm.standardize("action", torch.zeros(action.shape[1])).expand_as(action).clone()
    return {
        "true": action,
        "null": null,
        "shuffled": action[torch.randperm(len(action), generator=gen)],
        "gaussian": torch.randn(action.shape, generator=gen),
    }


@torch.no_grad()
def action_probes(module, data: SplitData, seed: int = 0, chunk: int = 256, progress: bool = True) -> Probe:
    """Fig. 5B: prediction error with the true, null and random actions, and distance of predictions to s_t.

    ``rmse`` is against the truth at t+1; ``distance_to_input`` is the RMSE between the prediction and the
    input state s_t (for flow: the RMS of the predicted flow, i.e. its distance to no motion), with the
    joints the action commands (the layout's ``commanded``: q1, q2, q3 for our finger) also on their own
    (``arm_distance_to_input``, in their units; ``..._in_std``: pooled over them, each in units of its data std,
    so that rad and m weigh alike). ``reference`` holds the distance of the true s_t+1 to s_t: how much the
    world really moved.
    """
    cvae, norm, outputs = module.model, module.normalization(), module.model.outputs
    b = data.batch
    conditions = action_conditions(norm, b["action"], seed)
    true = targets(norm, b, outputs)
    state = {m: input_state(norm, b, m) for m in outputs}
    mu, _ = encode(cvae, b, chunk)
    numbers: dict = {"conditions": list(conditions), "n_inputs": len(data), "seed": seed,
                     "units": units(module.layout), "rmse": {}, "distance_to_input": {}, "rmse_change": {},
                     "rmse_change_percent": {}}
    arm, arm_names, arm_units = arm_joints(module.layout)
    per_joint = "proprio" in outputs and bool(arm)  # the commanded joints on their own, where the action has some
    if per_joint:
        numbers["arm_joints"], numbers["arm_units"] = arm_names, arm_units
        numbers["arm_distance_to_input"], numbers["arm_distance_to_input_in_std"] = {}, {}
        arm_std = norm.std["proprio"][arm].double()
    for name, action in tqdm(conditions.items(), desc="B actions", disable=not progress, leave=False):
        pred = physical(norm, decode(cvae, mu, action, b, chunk))
        numbers["rmse"][name] = {m: rmse(pred[m], true[m]) for m in outputs}
        numbers["distance_to_input"][name] = {m: rmse(pred[m], state[m]) for m in outputs}
        if per_joint:
            moved = (pred["proprio"][:, arm] - state["proprio"][:, arm]).double()
            numbers["arm_distance_to_input"][name] = dict(zip(arm_names, moved.square().mean(0).sqrt().tolist()))
            numbers["arm_distance_to_input_in_std"][name] = rmse(moved / arm_std)
    for name in conditions:
        numbers["rmse_change"][name] = {m: numbers["rmse"][name][m] - numbers["rmse"]["true"][m] for m in outputs}
        numbers["rmse_change_percent"][name] = {
            m: (100 * numbers["rmse_change"][name][m] / numbers["rmse"]["true"][m]
                if numbers["rmse"]["true"][m] > 0 else None)
            for m in outputs
        }
    numbers["reference"] = {"truth_distance_to_input": {m: rmse(true[m], state[m]) for m in outputs}}
    if per_joint:
        moved = (true["proprio"][:, arm] - state["proprio"][:, arm]).double()
        numbers["reference"]["truth_arm_distance_to_input"] = dict(zip(arm_names,
                                                                        moved.square().mean(0).sqrt().tolist()))
        numbers["reference"]["truth_arm_distance_to_input_in_std"] = rmse(moved / arm_std)
    numbers = jsonable(numbers)
    return Probe("action_probes", numbers, action_probes_figure(numbers))


# ----------------------------------------------------------------------------------------- C, D: synthetic inputs


@torch.no_grad()
def synthetic_observations(module, data: SplitData, scales: Sequence[float] = DEFAULT_SCALES, seed: int = 0,
                           examples: Sequence[int] | None = None, chunk: int = 256, progress: bool = True) -> Probe:
    """Fig. 5C: z = mu + scale * latent_std * eps, the true action held.

    ``latent_std`` is the per-dimension std of the encoded means over the split (the spread of the data in
    the encoded space), ``eps`` one seeded white-noise draw per sample, the same for every scale.
    ``divergence`` is the RMSE between the noisy and the clean (scale 0) prediction, ``rmse`` the error
    against the truth at t+1, both per scale, physical units.
    """
    cvae, norm, outputs = module.model, module.normalization(), module.model.outputs
    b = data.batch
    examples = list(examples) if examples is not None else default_examples(data, norm, 2, seed)
    mu, _ = encode(cvae, b, chunk)
    latent_std = mu.std(dim=0) if len(mu) > 1 else torch.ones(mu.shape[1])
    eps = torch.randn(mu.shape, generator=torch.Generator().manual_seed(seed))
    true = targets(norm, b, outputs)
    clean = physical(norm, decode(cvae, mu, b["action"], b, chunk))
    numbers: dict = {"scales": [float(s) for s in scales], "latent_std_mean": float(latent_std.mean()), "seed": seed,
                     "n_inputs": len(data), "units": units(module.layout), "divergence": {m: [] for m in outputs},
                     "rmse": {m: [] for m in outputs}}
    panels: dict = {"scales": numbers["scales"], "pred": [], "true": {m: true[m][examples] for m in outputs}}
    if "flow" in outputs:
        numbers["flow_rms"] = []
    for s in tqdm(scales, desc="C observations", disable=not progress, leave=False):
        noisy = mu + float(s) * latent_std * eps
        pred = clean if s == 0 else physical(norm, decode(cvae, noisy, b["action"], b, chunk))
        for m in outputs:
            numbers["divergence"][m].append(rmse(pred[m], clean[m]))
            numbers["rmse"][m].append(rmse(pred[m], true[m]))
        if "flow" in outputs:
            numbers["flow_rms"].append(rmse(pred["flow"]))
        panels["pred"].append({m: pred[m][examples] for m in outputs})
    numbers["examples"] = [
        {"index": int(i), "episode": int(data.episode[i]), "step": int(data.step[i]),
         "true_total_force": float(true["force"][i].sum()) if "force" in outputs else None,
         "predicted_total_force": [float(p["force"][k].sum()) for p in panels["pred"]] if "force" in outputs else None}
        for k, i in enumerate(examples)
    ]
    numbers = jsonable(numbers)
    flow_max = flow_scale(module.normalization()) if "flow" in outputs else 1.0
    fig = synthetic_observations_figure(numbers, panels, flow_max)
    return Probe("synthetic_observations", numbers, fig)


@torch.no_grad()
def synthetic_actions(module, data: SplitData, index: int | None = None, grid: int = 5,
                      axes: tuple[int, int] | None = None, progress: bool = True) -> Probe:
    """Fig. 5D: the observation ``index`` held, the action swept ("what would happen if").

    A ``grid`` x ``grid`` grid over the action components ``axes`` (default the first and the last: dq1 x dq3
    for our finger), each from the split's min to max, the other component at the split's median; and each
    component swept alone (the others at their medians). Per action: predicted force per link, the predicted
    change of the joints the action commands (the layout's ``commanded``: predicted q(t+1) - q(t)) and the RMS
    of the predicted flow. ``sweeps[c]["gain"]`` is the slope of the predicted change of joint c against the
    commanded change, beside the same slope in the data (where the action commands one joint per component).
    """
    if grid < 2:
        raise ValueError(f"grid must be >= 2, got {grid}")
    cvae, norm, outputs = module.model, module.normalization(), module.model.outputs
    names = module.layout.channel_names("action")
    axes = (0, len(names) - 1) if axes is None else axes
    index = default_examples(data, norm, 1)[0] if index is None else int(index)
    a_phys = norm.destandardize("action", data.batch["action"])
    lo, hi, med = a_phys.min(0).values, a_phys.max(0).values, a_phys.median(0).values
    values = [torch.linspace(float(lo[c]), float(hi[c]), grid) for c in range(a_phys.shape[1])]
    ax_r, ax_c = axes[1], axes[0]  # rows: second axis, columns: first
    grid_actions = med.repeat(grid, grid, 1)
    grid_actions[..., ax_c] = values[ax_c][None, :]
    grid_actions[..., ax_r] = values[ax_r][:, None]
    sweep_actions = []
    for c in range(a_phys.shape[1]):
        a = med.repeat(grid, 1)
        a[:, c] = values[c]
        sweep_actions.append(a)
    actions = torch.cat([grid_actions.reshape(-1, a_phys.shape[1]), *sweep_actions])
    held = data.take([index])
    mu, _ = cvae.encode(held)
    with tqdm(total=1, desc="D actions", disable=not progress, leave=False) as bar:
        state = {m: v.expand(len(actions), *v.shape[1:]) for m, v in residual_state(cvae, held).items()}
        pred = physical(norm, decode(cvae, mu.expand(len(actions), -1), norm.standardize("action", actions), state))
        bar.update()
    n_grid = grid * grid
    numbers: dict = {
        "index": index, "episode": int(data.episode[index]), "step": int(data.step[index]), "grid": grid,
        "axes": [names[ax_c], names[ax_r]], "rows": names[ax_r], "columns": names[ax_c],
        "values": {names[c]: values[c] for c in range(len(values))}, "median": dict(zip(names, med.tolist())),
        "true_action": dict(zip(names, a_phys[index].tolist())), "units": units(module.layout),
    }
    panels: dict = {"grid": grid}
    if "force" in outputs:
        force = pred["force"][:n_grid].reshape(grid, grid, -1)
        numbers.update(total_force=force.sum(-1), max_force=force.max(-1).values, force=force,
                       true_next_force=norm.destandardize("force", held["next_force"])[0])
        panels["force"] = force
    arm = arm_joints(module.layout)[0]
    if "proprio" in outputs and len(arm) == len(names):  # each action component commands one joint
        q_t = norm.destandardize("proprio", held["proprio"])[0, arm]
        delta = pred["proprio"][:, arm] - q_t
        numbers["delta_q"] = delta[:n_grid].reshape(grid, grid, len(arm))
        true_delta = (norm.destandardize("proprio", data.batch["next_proprio"])
                      - norm.destandardize("proprio", data.batch["proprio"]))[:, arm]
        numbers["sweeps"] = {}
        for c, name in enumerate(names):
            d = delta[n_grid + c * grid: n_grid + (c + 1) * grid, c]
            numbers["sweeps"][name] = {"values": values[c], "delta": d, "gain": _slope(values[c], d),
                                       "data_gain": _slope(a_phys[:, c], true_delta[:, c])}
    if "flow" in outputs:
        flow = pred["flow"][:n_grid]
        numbers["flow_rms"] = flow.square().mean(dim=(1, 2, 3)).sqrt().reshape(grid, grid)
        panels["flow"] = flow.reshape(grid, grid, *flow.shape[1:])
    numbers = jsonable(numbers)
    fig = synthetic_actions_figure(numbers, panels, flow_scale(module.normalization()) if "flow" in outputs else 1.0)
    return Probe("synthetic_actions", numbers, fig)


def _slope(x: Tensor, y: Tensor) -> float | None:
    x, y = x.double(), y.double()
    dx = x - x.mean()
    denom = float(dx.square().sum())
    return float((dx * (y - y.mean())).sum()) / denom if denom > 0 else None
