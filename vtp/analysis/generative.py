"""Generative probes of a trained perception model (paper, "Analysis of generative properties", Fig. 5).

The decoders are held fixed and the model is fed manipulated latents or actions:

- A  `sampling_stability`: error of the average of n latent samples from the same encoded distribution.
- B  `action_probes`: the true action replaced by the null action or by random actions.
- C  `synthetic_observations`: white noise added to the encoded latent, the action held.
- D  `synthetic_actions`: one observation held, the action swept over the action space ("what would happen if").
- E  `rollouts`: predictions fed back as the next input for K steps, against persistence and one-step prediction.

Feature importance lives in `vtp.analysis.importance`. Every probe returns a `Probe`: JSON-ready numbers
(python floats and lists, errors in physical units: rad and m for proprioception, N for force, px for
flow) and a matplotlib Figure. The split is held in memory as standardised tensors (`SplitData`), as the
data module yields them; predictions are de-normalised with the model's own statistics.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import torch
from matplotlib.figure import Figure
from torch import Tensor
from tqdm import tqdm

from vtp.analysis.latent import jsonable
from vtp.cases import UNITS
from vtp.data.normalization import Normalization
from vtp.data.schema import ACTION_NAMES, N_FINGER_JOINTS
from vtp.model.cvae import TARGET_KEYS, PerceptionCVAE
from vtp.model.figures import flow_scale

# batch keys every probe may read, beyond what the model needs (persistence baselines, distances to s_t)
ANALYSIS_KEYS = ("vision", "proprio", "force", "action", "next_proprio", "next_force")
ARM = slice(N_FINGER_JOINTS, N_FINGER_JOINTS + 3)  # q1, q2, q3 within proprio
ARM_NAMES = ("q1", "q2", "q3")
DEFAULT_N_SAMPLES = (1, 2, 4, 8, 16, 32)
DEFAULT_SCALES = (0.0, 0.1, 0.5, 1.0, 2.0)


class Probe(NamedTuple):
    name: str
    numbers: dict  # JSON-serialisable
    figure: Figure


# ----------------------------------------------------------------------------------------- the split


@dataclass
class SplitData:
    """(The first samples of) a split in memory: standardised tensors, in the loader's fixed order."""

    batch: dict[str, Tensor]
    episode: np.ndarray
    step: np.ndarray
    split: str = "test"

    def __len__(self) -> int:
        return len(self.episode)

    def take(self, index, keys: Sequence[str] | None = None) -> dict[str, Tensor]:
        """Rows ``index`` (a slice, or integer indices) of every key (or of ``keys``)."""
        if not isinstance(index, slice):
            index = torch.as_tensor(np.asarray(index), dtype=torch.long)
        return {k: v[index] for k, v in self.batch.items() if keys is None or k in keys}


def load_split(dm, split: str = "test", max_samples: int | None = None, progress: bool = False,
               normalization: Normalization | None = None) -> SplitData:
    """Read ``split`` of a ShardDataModule in its stored order (episode, then step), standardised with
    ``normalization`` (the model's own: vtp.analysis.loading.model_normalization) or else the data's."""
    if max_samples is not None and max_samples < 1:
        raise ValueError(f"max_samples must be positive, got {max_samples}")
    total = dm.samples(split) if max_samples is None else min(max_samples, dm.samples(split))
    parts: dict[str, list[Tensor]] = {}
    seen = 0
    with tqdm(total=total, desc=f"read {split}", unit="sample", disable=not progress, leave=False) as bar:
        for batch in dm.split_loader(split, normalization=normalization):
            for k, v in batch.items():
                parts.setdefault(k, []).append(torch.as_tensor(v))
            n = len(batch["action"])
            seen += n
            bar.update(n)
            if max_samples is not None and seen >= max_samples:
                break
    if not parts:
        raise ValueError(f"split {split!r} of {dm.root} is empty")
    cat = {k: torch.cat(v)[:max_samples] for k, v in parts.items()}
    episode, step = cat.pop("episode").numpy(), cat.pop("step").numpy()
    return SplitData({k: v.float() for k, v in cat.items()}, episode, step, split)


# ----------------------------------------------------------------------------------------- model helpers


def _slices(n: int, size: int) -> list[slice]:
    return [slice(s, min(s + size, n)) for s in range(0, n, size)]


@torch.no_grad()
def predict(cvae: PerceptionCVAE, batch: Mapping[str, Tensor], chunk: int = 256) -> dict[str, Tensor]:
    """Mean-latent predictions (standardised) of a batch, ``chunk`` samples at a time."""
    n = len(batch["action"])
    parts = [cvae({k: v[s] for k, v in batch.items()}, sample=False).predictions for s in _slices(n, chunk)]
    return {m: torch.cat([p[m] for p in parts]) for m in cvae.outputs}


@torch.no_grad()
def encode(cvae: PerceptionCVAE, batch: Mapping[str, Tensor], chunk: int = 256) -> tuple[Tensor, Tensor]:
    n = len(batch["action"])
    parts = [cvae.encode({k: v[s] for k, v in batch.items()}) for s in _slices(n, chunk)]
    return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])


def residual_state(cvae: PerceptionCVAE, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """What ``PerceptionCVAE.decode`` adds back for outputs predicted as a change of their input (s_t)."""
    return {m: batch[m] for m in getattr(cvae, "residual", [])}


@torch.no_grad()
def decode(cvae: PerceptionCVAE, z: Tensor, action: Tensor, batch: Mapping[str, Tensor], chunk: int = 256) -> dict[str, Tensor]:
    """Standardised predictions from encoded latents ``z`` conditioned on standardised ``action``; ``batch``
    holds the states at t that residual outputs are added to (the same rows as ``z``)."""
    state = residual_state(cvae, batch)
    parts = [cvae.decode(cvae.condition(z[s], action[s]), {m: v[s] for m, v in state.items()}) for s in _slices(len(z), chunk)]
    return {m: torch.cat([p[m] for p in parts]) for m in cvae.outputs}


def physical(norm: Normalization, preds: Mapping[str, Tensor]) -> dict[str, Tensor]:
    return {m: norm.denormalize(m, p) for m, p in preds.items()}


def targets(norm: Normalization, batch: Mapping[str, Tensor], outputs: Sequence[str]) -> dict[str, Tensor]:
    """The truth at t+1 of each output modality, in physical units."""
    return {m: norm.denormalize(m, batch[TARGET_KEYS[m]]) for m in outputs}


def rmse(a: Tensor, b: Tensor | float = 0.0) -> float:
    """RMSE over every element (the convention of the model's own RMSE metric)."""
    return float(torch.sqrt(torch.mean(torch.square(a.double() - (b.double() if torch.is_tensor(b) else b)))))


def _input_state(norm: Normalization, batch: Mapping[str, Tensor], m: str) -> Tensor:
    """s_t for an output modality in physical units; for flow, no motion."""
    if m == "flow":
        return torch.zeros(())
    return norm.denormalize(m, batch[m])


def default_examples(data: SplitData, norm: Normalization, n: int = 2, seed: int = 0) -> list[int]:
    """Samples for the panels: the one with the largest total force at t+1, then seeded random others."""
    total = norm.denormalize("force", data.batch["next_force"]).sum(dim=1)
    first = int(total.argmax())
    rest = [i for i in np.random.default_rng(seed).permutation(len(data)).tolist() if i != first]
    return [first, *rest[: max(0, n - 1)]]


def model_label(module) -> str:
    return f"latent {module.hparams.latent_dim}"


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
    slices = _slices(len(data), chunk)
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
            "unit": UNITS[m],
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
    arm joints q1..q3 also on their own (``arm_distance_to_input``, rad and m; ``..._in_std``: pooled over
    the three, each in units of its data std, so that rad and m weigh alike). ``reference`` holds the
    distance of the true s_t+1 to s_t: how much the world really moved.
    """
    from vtp.analysis.generative_plots import action_probes_figure

    cvae, norm, outputs = module.model, module.normalization(), module.model.outputs
    b = data.batch
    conditions = action_conditions(norm, b["action"], seed)
    true = targets(norm, b, outputs)
    state = {m: _input_state(norm, b, m) for m in outputs}
    mu, _ = encode(cvae, b, chunk)
    numbers: dict = {"conditions": list(conditions), "n_inputs": len(data), "seed": seed, "units": UNITS, "rmse": {},
                     "distance_to_input": {}, "rmse_change": {}, "rmse_change_percent": {}}
    if "proprio" in outputs:
        numbers["arm_distance_to_input"], numbers["arm_distance_to_input_in_std"] = {}, {}
        arm_std = norm.std["proprio"][ARM].double()
    for name, action in tqdm(conditions.items(), desc="B actions", disable=not progress, leave=False):
        pred = physical(norm, decode(cvae, mu, action, b, chunk))
        numbers["rmse"][name] = {m: rmse(pred[m], true[m]) for m in outputs}
        numbers["distance_to_input"][name] = {m: rmse(pred[m], state[m]) for m in outputs}
        if "proprio" in outputs:
            arm = (pred["proprio"][:, ARM] - state["proprio"][:, ARM]).double()
            numbers["arm_distance_to_input"][name] = dict(zip(ARM_NAMES, arm.square().mean(0).sqrt().tolist()))
            numbers["arm_distance_to_input_in_std"][name] = rmse(arm / arm_std)
    for name in conditions:
        numbers["rmse_change"][name] = {m: numbers["rmse"][name][m] - numbers["rmse"]["true"][m] for m in outputs}
        numbers["rmse_change_percent"][name] = {
            m: 100 * numbers["rmse_change"][name][m] / numbers["rmse"]["true"][m] if numbers["rmse"]["true"][m] > 0 else None
            for m in outputs
        }
    numbers["reference"] = {"truth_distance_to_input": {m: rmse(true[m], state[m]) for m in outputs}}
    if "proprio" in outputs:
        arm = (true["proprio"][:, ARM] - state["proprio"][:, ARM]).double()
        numbers["reference"]["truth_arm_distance_to_input"] = dict(zip(ARM_NAMES, arm.square().mean(0).sqrt().tolist()))
        numbers["reference"]["truth_arm_distance_to_input_in_std"] = rmse(arm / arm_std)
    numbers = jsonable(numbers)
    return Probe("action_probes", numbers, action_probes_figure(numbers))


# ----------------------------------------------------------------------------------------- C: observations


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
                     "n_inputs": len(data), "units": UNITS, "divergence": {m: [] for m in outputs},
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


# ----------------------------------------------------------------------------------------- D: actions swept


@torch.no_grad()
def synthetic_actions(module, data: SplitData, index: int | None = None, grid: int = 5, axes: tuple[int, int] = (0, 2),
                      progress: bool = True) -> Probe:
    """Fig. 5D: the observation ``index`` held, the action swept ("what would happen if").

    A ``grid`` x ``grid`` grid over the action components ``axes`` (default dq1 x dq3), each from the
    split's min to max, the other component at the split's median; and each component swept alone (the
    others at their medians). Per action: predicted force per link, the predicted change of the arm
    joints (predicted q(t+1) - q(t)) and the RMS of the predicted flow. ``sweeps[c]["gain"]`` is the slope
    of the predicted change of joint c against the commanded change, beside the same slope in the data.
    """
    from vtp.analysis.generative_plots import synthetic_actions_figure

    if grid < 2:
        raise ValueError(f"grid must be >= 2, got {grid}")
    cvae, norm, outputs = module.model, module.normalization(), module.model.outputs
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
        "axes": [ACTION_NAMES[ax_c], ACTION_NAMES[ax_r]], "rows": ACTION_NAMES[ax_r], "columns": ACTION_NAMES[ax_c],
        "values": {ACTION_NAMES[c]: values[c] for c in range(len(values))}, "median": dict(zip(ACTION_NAMES, med.tolist())),
        "true_action": dict(zip(ACTION_NAMES, a_phys[index].tolist())), "units": UNITS,
    }
    panels: dict = {"grid": grid}
    if "force" in outputs:
        force = pred["force"][:n_grid].reshape(grid, grid, -1)
        numbers.update(total_force=force.sum(-1), max_force=force.max(-1).values, force=force,
                       true_next_force=norm.denormalize("force", held["next_force"])[0])
        panels["force"] = force
    if "proprio" in outputs:
        q_t = norm.denormalize("proprio", held["proprio"])[0, ARM]
        delta = pred["proprio"][:, ARM] - q_t
        numbers["delta_q"] = delta[:n_grid].reshape(grid, grid, 3)
        true_delta = (norm.denormalize("proprio", data.batch["next_proprio"]) - norm.denormalize("proprio", data.batch["proprio"]))[:, ARM]
        numbers["sweeps"] = {}
        for c, name in enumerate(ACTION_NAMES):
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


# ----------------------------------------------------------------------------------------- E: feedback loop


def find_windows(episode: np.ndarray, step: np.ndarray, horizon: int) -> np.ndarray:
    """[W, horizon] sample indices of every run of ``horizon`` consecutive steps within one episode."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    lookup = {(int(e), int(s)): i for i, (e, s) in enumerate(zip(episode, step))}
    rows = []
    for e, s in zip(episode, step):
        row = [lookup.get((int(e), int(s) + k)) for k in range(horizon)]
        if None not in row:
            rows.append(row)
    return np.array(rows, dtype=np.int64).reshape(-1, horizon)


def forward_warp(image: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Approximately warp frame t [H, W, C] forward by the flow t->t+1 [H, W, 2] (pixels): frame t+1.

    Exact forward warping would splat each pixel p of frame t to p + flow(p). This samples frame t at
    q - flow(q) instead (cv2.remap with the negated flow, looked up at the target pixel q): the usual
    backward approximation, exact where the flow is locally constant, smeared at motion boundaries.
    (``vtp.sim.flow.warp_back`` is the opposite direction: frame t from frame t+1.)
    """
    v, u = np.mgrid[0: flow.shape[0], 0: flow.shape[1]].astype(np.float32)
    map_x, map_y = u - flow[..., 0].astype(np.float32), v - flow[..., 1].astype(np.float32)
    out = cv2.remap(np.ascontiguousarray(image, dtype=np.float32), map_x, map_y, interpolation=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(image.shape)


def _warp_vision(norm: Normalization, vision: Tensor, flow: Tensor) -> Tensor:
    """Standardised frames [N, 3, H, W] warped by standardised flow [N, 2, H, W]."""
    img = norm.denormalize("vision", vision).permute(0, 2, 3, 1).numpy()
    px = norm.denormalize("flow", flow).permute(0, 2, 3, 1).numpy()
    warped = np.stack([np.clip(forward_warp(i, f), 0.0, 1.0) for i, f in zip(img, px)])
    return norm.normalize("vision", torch.from_numpy(warped).permute(0, 3, 1, 2).contiguous())


@torch.no_grad()
def rollout_predictions(module, data: SplitData, windows: np.ndarray, vision_feedback: str = "hold", chunk: int = 256,
                        progress: bool = False) -> dict[str, dict[str, Tensor]]:
    """Closed-loop and one-step predictions over ``windows`` [W, K] (standardised, [K, W, ...] per modality).

    Step k predicts s_t+k+1 from the action of sample t+k and, in closed loop, from the fed-back state:
    predicted proprioception (and force, were it an input) directly, as next_* shares the statistics of
    the input; velocity as the predicted change of proprioception; for vision, with a flow output, frame t+k
    forward-warped by the predicted flow; otherwise
    the first frame is held (``vision_feedback="hold"``) or the true frame is given (``"true"``).
    ``onestep`` predicts each step from the true state. With K = 1 both are the same computation.
    Returns {"rollout": ..., "onestep": ..., "vision": [K, W, 3, H, W] fed-back frames, when vision is an input}.
    """
    if vision_feedback not in ("hold", "true"):
        raise ValueError(f"vision_feedback must be 'hold' or 'true', got {vision_feedback!r}")
    cvae, norm = module.model, module.normalization()
    inputs, outputs = cvae.inputs, cvae.outputs
    windows = torch.as_tensor(windows, dtype=torch.long)
    horizon = windows.shape[1]
    b = data.batch
    state = {m: b[m][windows[:, 0]] for m in inputs}
    rollout: dict[str, list[Tensor]] = {m: [] for m in outputs}
    onestep: dict[str, list[Tensor]] = {m: [] for m in outputs}
    frames: list[Tensor] = []
    for k in tqdm(range(horizon), desc="E rollouts", disable=not progress, leave=False):
        idx = windows[:, k]
        action = b["action"][idx]
        if "vision" in inputs:
            frames.append(state["vision"])
        pred = predict(cvae, {**state, "action": action}, chunk)
        one = predict(cvae, {**{m: b[m][idx] for m in inputs}, "action": action}, chunk)
        for m in outputs:
            rollout[m].append(pred[m])
            onestep[m].append(one[m])
        if k + 1 == horizon:
            break
        nxt = {}
        for m in inputs:
            if m in outputs:
                nxt[m] = pred[m]
            elif m == "velocity" and "proprio" in outputs and "proprio" in state:  # standardised alike: the change of standardised proprio
                nxt[m] = pred["proprio"] - state["proprio"]
            elif m == "vision" and "flow" in outputs:
                nxt[m] = _warp_vision(norm, state[m], pred["flow"])
            elif vision_feedback == "true":
                nxt[m] = b[m][windows[:, k + 1]]
            else:
                nxt[m] = state[m]
        state = nxt
    out = {"rollout": {m: torch.stack(v) for m, v in rollout.items()}, "onestep": {m: torch.stack(v) for m, v in onestep.items()}}
    if frames:
        out["vision"] = torch.stack(frames)
    return out


def rollouts(module, data: SplitData, horizon: int = 5, vision_feedback: str = "hold", chunk: int = 256,
             max_windows: int | None = None, seed: int = 0, progress: bool = True) -> Probe:
    """Fig. 5E: RMSE against horizon k = 1..K of closed-loop rollouts, one-step predictions and persistence.

    Every start point whose K consecutive steps lie in one episode is used (``max_windows``: a seeded
    subset). Persistence predicts s_t+k = s_t (no motion for flow). ``feedback_mismatch`` checks the data:
    the largest |next_proprio(t) - proprio(t+1)| (standardised) over the windows, 0 for contiguous samples.
    """
    from vtp.analysis.generative_plots import rollouts_figure

    cvae, norm, outputs = module.model, module.normalization(), module.model.outputs
    windows = find_windows(data.episode, data.step, horizon)
    if len(windows) == 0:
        raise ValueError(f"no run of {horizon} consecutive steps within one episode in {len(data)} samples: lower --horizon")
    if max_windows is not None and len(windows) > max_windows:
        keep = np.sort(np.random.default_rng(seed).choice(len(windows), max_windows, replace=False))
        windows = windows[keep]
    res = rollout_predictions(module, data, windows, vision_feedback, chunk, progress)
    b, w = data.batch, torch.as_tensor(windows)
    start = {m: torch.zeros(()) if m == "flow" else norm.denormalize(m, b[m][w[:, 0]]) for m in outputs}
    numbers: dict = {"horizon": horizon, "n_windows": len(windows), "n_inputs": len(data), "vision_feedback": vision_feedback,
                     "fed_back": [m for m in cvae.inputs if m in outputs or (m == "vision" and "flow" in outputs)],
                     "units": UNITS, "rmse": {"rollout": {}, "onestep": {}, "persistence": {}}}
    true_k = {m: torch.stack([norm.denormalize(m, b[TARGET_KEYS[m]][w[:, k]]) for k in range(horizon)]) for m in outputs}
    for m in outputs:
        roll, one = norm.denormalize(m, res["rollout"][m]), norm.denormalize(m, res["onestep"][m])
        numbers["rmse"]["rollout"][m] = [rmse(roll[k], true_k[m][k]) for k in range(horizon)]
        numbers["rmse"]["onestep"][m] = [rmse(one[k], true_k[m][k]) for k in range(horizon)]
        numbers["rmse"]["persistence"][m] = [rmse(true_k[m][k], start[m]) for k in range(horizon)]
    if horizon > 1:
        numbers["feedback_mismatch"] = float((b["next_proprio"][w[:, :-1]] - b["proprio"][w[:, 1:]]).abs().max())
    panels: dict = {}
    if "force" in outputs:  # the window with the most force over its horizon
        total_true = true_k["force"].sum(-1)  # [K, W]
        j = int(total_true.sum(0).argmax())
        panels["force_window"] = {
            "index": int(windows[j, 0]), "true": total_true[:, j],
            "rollout": norm.denormalize("force", res["rollout"]["force"][:, j]).sum(-1),
            "onestep": norm.denormalize("force", res["onestep"]["force"][:, j]).sum(-1),
            "start": start["force"][j].sum(),
        }
        numbers["example_window"] = {"start_index": int(windows[j, 0]), "episode": int(data.episode[windows[j, 0]]),
                                     "step": int(data.step[windows[j, 0]]), **{k: v for k, v in panels["force_window"].items() if k != "index"}}
    if "vision" in res and horizon > 1:  # the frames fed back at steps 1..K-1 against the true frames t+1..t+K-1
        fed = norm.denormalize("vision", res["vision"][1:])
        truth = torch.stack([norm.denormalize("vision", b["vision"][w[:, k]]) for k in range(1, horizon)])
        first = norm.denormalize("vision", b["vision"][w[:, 0]])
        numbers["vision_rmse"] = {"fed_back": [rmse(fed[k], truth[k]) for k in range(horizon - 1)],
                                  "first_frame": [rmse(first, truth[k]) for k in range(horizon - 1)]}
        col = int(np.flatnonzero(windows[:, 0] == panels["force_window"]["index"])[0]) if "force_window" in panels else 0
        label = "warped" if "flow" in outputs else ("held" if vision_feedback == "hold" else "given")
        panels["frames"] = {"true": truth[:, col], "fed_back": fed[:, col], "first": first[col], "label": label}
    numbers = jsonable(numbers)
    return Probe("rollouts", numbers, rollouts_figure(numbers, panels))
