"""Fig. 5E, the feedback loop: predictions fed back as the next input for K steps (vtp.analysis.generative, E).

Predicted proprioception is fed back as it is (next_* shares the input's statistics), velocity as the predicted
change of proprioception, and vision, where flow is an output, as the frame forward-warped by the predicted flow.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from vtp.analysis.latent import jsonable
from vtp.analysis.split_data import Probe, SplitData, input_state, predict, rmse
from vtp.core.modalities import MODALITIES, TARGET_KEYS, motion_output, units
from vtp.data.normalization import Statistics
from vtp.evaluation import rollout_metrics
from vtp.sim.flow import forward_warp


def feedback(m: str, inputs: Sequence[str], outputs: Sequence[str]) -> str | None:
    """How a rollout feeds input ``m`` back at the next step.

    Args:
        m: an input modality of the model.
        inputs: the model's input modalities.
        outputs: its output modalities.

    Returns:
        ``"predicted"`` (it is an output), ``"change"`` (derived as the change of its source since the previous
        step, and the source is predicted: velocity), ``"warped"`` (an image forward-warped by the predicted
        motion of it: the camera's frame by flow), or None: nothing predicts it (held, or given true).
    """
    spec = MODALITIES[m]
    if m in outputs:
        return "predicted"
    if spec.derive == "previous" and spec.source in outputs and spec.source in inputs:
        return "change"
    if motion_output(m, outputs) is not None:
        return "warped"
    return None


def _warp(norm: Statistics, image: str, frames: Tensor, motion: str, moved: Tensor) -> Tensor:
    """Standardised frames of ``image`` [N, C, H, W] warped by the standardised prediction of their motion
    ``motion`` [N, 2, H, W] (vision's frames by flow)."""
    img = norm.destandardize(image, frames).permute(0, 2, 3, 1).numpy()
    px = norm.destandardize(motion, moved).permute(0, 2, 3, 1).numpy()
    warped = np.stack([np.clip(forward_warp(i, f), 0.0, 1.0) for i, f in zip(img, px)])
    return norm.standardize(image, torch.from_numpy(warped).permute(0, 3, 1, 2).contiguous())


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
            how = feedback(m, inputs, outputs)
            if how == "predicted":
                nxt[m] = pred[m]
            elif how == "change":  # standardised alike (velocity, proprio): the change of the standardised source
                source = MODALITIES[m].source
                nxt[m] = pred[source] - state[source]
            elif how == "warped":
                motion = motion_output(m, outputs)
                nxt[m] = _warp(norm, m, state[m], motion, pred[motion])
            elif vision_feedback == "true":
                nxt[m] = b[m][windows[:, k + 1]]
            else:
                nxt[m] = state[m]
        state = nxt
    out = {"rollout": {m: torch.stack(v) for m, v in rollout.items()},
           "onestep": {m: torch.stack(v) for m, v in onestep.items()}}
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
    windows = rollout_metrics.windows(data.episode, data.step, horizon)
    if len(windows) == 0:
        raise ValueError(f"no run of {horizon} consecutive steps within one episode in {len(data)} samples: "
                         "lower --horizon")
    if max_windows is not None and len(windows) > max_windows:
        keep = np.sort(np.random.default_rng(seed).choice(len(windows), max_windows, replace=False))
        windows = windows[keep]
    res = rollout_predictions(module, data, windows, vision_feedback, chunk, progress)
    b, w = data.batch, torch.as_tensor(windows)
    at_start = data.take(w[:, 0], keys=outputs)
    start = {m: input_state(norm, at_start, m) for m in outputs}  # persistence: s_t+k = s_t
    numbers: dict = {"horizon": horizon, "n_windows": len(windows), "n_inputs": len(data),
                     "vision_feedback": vision_feedback,
                     "fed_back": [m for m in cvae.inputs if feedback(m, cvae.inputs, outputs)],
                     "units": units(module.layout), "rmse": {"rollout": {}, "onestep": {}, "persistence": {}}}
    true_k = {m: torch.stack([norm.destandardize(m, b[TARGET_KEYS[m]][w[:, k]]) for k in range(horizon)])
              for m in outputs}
    for m in outputs:
        roll, one = norm.destandardize(m, res["rollout"][m]), norm.destandardize(m, res["onestep"][m])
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
            "rollout": norm.destandardize("force", res["rollout"]["force"][:, j]).sum(-1),
            "onestep": norm.destandardize("force", res["onestep"]["force"][:, j]).sum(-1),
            "start": start["force"][j].sum(),
        }
        numbers["example_window"] = {"start_index": int(windows[j, 0]), "episode": int(data.episode[windows[j, 0]]),
                                     "step": int(data.step[windows[j, 0]]),
                                     **{k: v for k, v in panels["force_window"].items() if k != "index"}}
    if "vision" in res and horizon > 1:  # the frames fed back at steps 1..K-1 against the true frames t+1..t+K-1
        fed = norm.destandardize("vision", res["vision"][1:])
        truth = torch.stack([norm.destandardize("vision", b["vision"][w[:, k]]) for k in range(1, horizon)])
        first = norm.destandardize("vision", b["vision"][w[:, 0]])
        numbers["vision_rmse"] = {"fed_back": [rmse(fed[k], truth[k]) for k in range(horizon - 1)],
                                  "first_frame": [rmse(first, truth[k]) for k in range(horizon - 1)]}
        col = (int(np.flatnonzero(windows[:, 0] == panels["force_window"]["index"])[0])
               if "force_window" in panels else 0)
        label = "warped" if "flow" in outputs else ("held" if vision_feedback == "hold" else "given")
        panels["frames"] = {"true": truth[:, col], "fed_back": fed[:, col], "first": first[col], "label": label}
    numbers = jsonable(numbers)
    return Probe("rollouts", numbers, rollouts_figure(numbers, panels))
