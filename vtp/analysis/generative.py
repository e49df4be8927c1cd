"""Generative probes of a trained perception model (paper, "Analysis of generative properties", Fig. 5).

The decoders are held fixed and the model is fed manipulated latents or actions:

- A  `sampling_stability`: error of the average of n latent samples from the same encoded distribution.
- B  `action_probes`: the true action replaced by the null action or by random actions.
- C  `synthetic_observations`: white noise added to the encoded latent, the action held.
- D  `synthetic_actions`: one observation held, the action swept over the action space ("what would happen if").
- E  `rollouts`: predictions fed back as the next input for K steps, against persistence and one-step prediction
     (in `vtp.analysis.rollouts`).

Feature importance lives in `vtp.analysis.importance`. Every probe returns a `Probe`: JSON-ready numbers
(python floats and lists, errors in physical units: rad and m for proprioception, N for force, px for
flow) and a matplotlib Figure. The split is held in memory as standardised tensors (`SplitData`, in
`vtp.analysis.split_data` with the model calls the probes share); predictions are de-normalised with the
model's own statistics.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from vtp.analysis.latent import jsonable
from vtp.analysis.rollouts import find_windows, rollout_predictions, rollouts  # noqa: F401 (probe E)
from vtp.analysis.split_data import (  # noqa: F401 (the probes' shared parts, importable from here too)
    ANALYSIS_KEYS,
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
    load_split,
    model_label,
    physical,
    predict,
    residual_state,
    rmse,
    targets,
)
from vtp.analysis.synthetic_probes import synthetic_actions, synthetic_observations  # noqa: F401 (probes C, D)
from vtp.core.modalities import units
from vtp.data.normalization import Normalization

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
    result = {"label": model_label(module), "latent_dim": int(module.hparams.latent_dim), "n_samples": ns,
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
    from vtp.analysis.generative_plots import sampling_stability_figure

    if not isinstance(models, Mapping):
        models = {model_label(models): models}
    per_model = {
        label: sampling_stability_numbers(m, data, n_samples, seed, chunk, progress, desc=f"A sampling ({label})")
        for label, m in models.items()
    }
    return Probe("sampling_stability", jsonable({"models": per_model}), sampling_stability_figure(per_model))


# ----------------------------------------------------------------------------------------- B: actions


def action_conditions(norm: Normalization, action: Tensor, seed: int = 0) -> dict[str, Tensor]:
    """Standardised actions: true; null (zero in physical units, normalised); shuffled across the split
    (the data's action distribution); Gaussian with the data's mean and std (standard normal once standardised)."""
    gen = torch.Generator().manual_seed(seed)
    null = norm.normalize("action", torch.zeros(action.shape[1])).expand_as(action).clone()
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
    from vtp.analysis.generative_plots import action_probes_figure

    cvae, norm, outputs = module.model, module.normalization(), module.model.outputs
    b = data.batch
    conditions = action_conditions(norm, b["action"], seed)
    true = targets(norm, b, outputs)
    state = {m: input_state(norm, b, m) for m in outputs}
    mu, _ = encode(cvae, b, chunk)
    numbers: dict = {"conditions": list(conditions), "n_inputs": len(data), "seed": seed, "units": units(module.layout), "rmse": {},
                     "distance_to_input": {}, "rmse_change": {}, "rmse_change_percent": {}}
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
            m: 100 * numbers["rmse_change"][name][m] / numbers["rmse"]["true"][m] if numbers["rmse"]["true"][m] > 0 else None
            for m in outputs
        }
    numbers["reference"] = {"truth_distance_to_input": {m: rmse(true[m], state[m]) for m in outputs}}
    if per_joint:
        moved = (true["proprio"][:, arm] - state["proprio"][:, arm]).double()
        numbers["reference"]["truth_arm_distance_to_input"] = dict(zip(arm_names, moved.square().mean(0).sqrt().tolist()))
        numbers["reference"]["truth_arm_distance_to_input_in_std"] = rmse(moved / arm_std)
    numbers = jsonable(numbers)
    return Probe("action_probes", numbers, action_probes_figure(numbers))
