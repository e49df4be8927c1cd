"""Fig. 5C and 5D: the model fed synthetic observations (noise in the encoded latent) and synthetic actions
(an action grid swept around one sample), probes C and D of `vtp analyze generative` (vtp.analysis.generative)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from tqdm import tqdm

from vtp.analysis.latent import jsonable
from vtp.analysis.split_data import (
    DEFAULT_SCALES,
    Probe,
    SplitData,
    arm_joints,
    decode,
    default_examples,
    encode,
    physical,
    residual_state,
    rmse,
    targets,
)
from vtp.core.flow_colours import flow_scale
from vtp.core.modalities import units


@torch.no_grad()
def synthetic_observations(module, data: SplitData, scales: Sequence[float] = DEFAULT_SCALES, seed: int = 0,
                           examples: Sequence[int] | None = None, chunk: int = 256, progress: bool = True) -> Probe:
    """Fig. 5C: z = mu + scale * latent_std * eps, the true action held.

    ``latent_std`` is the per-dimension std of the encoded means over the split (the spread of the data in
    the encoded space), ``eps`` one seeded white-noise draw per sample, the same for every scale.
    ``divergence`` is the RMSE between the noisy and the clean (scale 0) prediction, ``rmse`` the error
    against the truth at t+1, both per scale, physical units.
    """
    from vtp.analysis.generative_plots import synthetic_observations_figure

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
        pred = clean if s == 0 else physical(norm, decode(cvae, mu + float(s) * latent_std * eps, b["action"], b, chunk))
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
    fig = synthetic_observations_figure(numbers, panels, flow_scale(module.normalization()) if "flow" in outputs else 1.0)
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
    from vtp.analysis.generative_plots import synthetic_actions_figure

    if grid < 2:
        raise ValueError(f"grid must be >= 2, got {grid}")
    cvae, norm, outputs = module.model, module.normalization(), module.model.outputs
    names = module.layout.channel_names("action")
    axes = (0, len(names) - 1) if axes is None else axes
    index = default_examples(data, norm, 1)[0] if index is None else int(index)
    a_phys = norm.denormalize("action", data.batch["action"])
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
        pred = physical(norm, decode(cvae, mu.expand(len(actions), -1), norm.normalize("action", actions), state))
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
                       true_next_force=norm.denormalize("force", held["next_force"])[0])
        panels["force"] = force
    arm = arm_joints(module.layout)[0]
    if "proprio" in outputs and len(arm) == len(names):  # each action component commands one joint
        q_t = norm.denormalize("proprio", held["proprio"])[0, arm]
        delta = pred["proprio"][:, arm] - q_t
        numbers["delta_q"] = delta[:n_grid].reshape(grid, grid, len(arm))
        true_delta = (norm.denormalize("proprio", data.batch["next_proprio"]) - norm.denormalize("proprio", data.batch["proprio"]))[:, arm]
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
