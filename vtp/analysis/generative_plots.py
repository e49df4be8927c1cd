"""Figures of the generative probes (paper Fig. 5) and of feature importance.

Built on ``matplotlib.figure.Figure`` (no pyplot state): headless, freed with their last reference.
Each takes the probe's JSON numbers (and, for image panels, the arrays the probe kept aside).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from vtp.core.flow_colours import flow_to_rgb

CONDITION_COLORS = {"true": "tab:green", "null": "tab:blue", "shuffled": "tab:orange", "gaussian": "tab:red"}


def _arr(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.array([np.nan if v is None else v for v in x], float) if isinstance(x, list) else np.asarray(x, float)


def _flow_rgb(flow, max_magnitude: float) -> np.ndarray:
    """[2, H, W] flow in pixels -> RGB."""
    return flow_to_rgb(np.moveaxis(_arr(flow), 0, -1), max_magnitude)


def _image(vision) -> np.ndarray:
    """[3, H, W] frame in [0, 1] -> [H, W, 3]."""
    return np.clip(np.moveaxis(_arr(vision), 0, -1), 0, 1)


def sampling_stability_figure(per_model: Mapping[str, dict]) -> Figure:
    """Fig. 5A: RMSE of the average of n latent samples vs n, one curve per model; the mean latent dashed."""
    modalities = list(next(iter(per_model.values()))["modalities"])
    fig = Figure(figsize=(4.2 * len(modalities), 6.2), layout="constrained")
    axes = fig.subplots(2, len(modalities), squeeze=False, height_ratios=[2.2, 1])
    labels = list(per_model)
    for j, m in enumerate(modalities):
        ax, ax_spread = axes[0, j], axes[1, j]
        unit = next(res["modalities"][m]["unit"] for res in per_model.values() if m in res["modalities"])
        for i, (label, res) in enumerate(per_model.items()):
            if m not in res["modalities"]:
                continue
            r, color = res["modalities"][m], f"C{i}"
            ax.plot(res["n_samples"], r["rmse_avg_of_n"], "o-", color=color, label=f"{label}: average of n samples")
            ax.axhline(r["rmse_mean_latent"], ls="--", color=color, lw=1, label=f"{label}: mean latent")
            ax.errorbar([res["n_samples"][0]], [r["rmse_single_draw"]], yerr=[r["rmse_single_draw_std"]], color=color,
                        capsize=3, fmt="none")
            ax_spread.bar(i, r["spread_std"], color=color)
        ax.set_xscale("log", base=2)
        ax.set(title=m, xlabel="latent samples n", ylabel=f"RMSE [{unit}]")
        ax_spread.set_xticks(range(len(labels)), labels, fontsize=8)
        ax_spread.set_ylabel(f"std across samples [{unit}]", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("sampling stability: predictions from latent samples of the same encoded distribution")
    return fig


def action_probes_figure(numbers: dict) -> Figure:
    """Fig. 5B: error against s_t+1 and distance to s_t, per action condition and output modality."""
    conditions, modalities = numbers["conditions"], list(numbers["rmse"]["true"])
    fig = Figure(figsize=(3.6 * len(modalities), 5.6), layout="constrained")
    axes = fig.subplots(2, len(modalities), squeeze=False)
    x = np.arange(len(conditions))
    colors = [CONDITION_COLORS.get(c, "grey") for c in conditions]
    for j, m in enumerate(modalities):
        err = [numbers["rmse"][c][m] for c in conditions]
        dist = [numbers["distance_to_input"][c][m] for c in conditions]
        axes[0, j].bar(x, err, color=colors)
        axes[0, j].set(title=m, ylabel=f"RMSE to s(t+1) [{numbers['units'][m]}]")
        axes[1, j].bar(x, dist, color=colors)
        axes[1, j].axhline(numbers["reference"]["truth_distance_to_input"][m], color="k", ls="--", lw=1,
                           label="true s(t+1)")
        axes[1, j].set(ylabel=f"distance to s(t) [{numbers['units'][m]}]")
        for ax in axes[:, j]:
            ax.set_xticks(x, conditions, fontsize=8)
    axes[1, 0].legend(fontsize=7)
    fig.suptitle("action probes: true, null and random actions (mean latent)")
    return fig


def synthetic_observations_figure(numbers: dict, panels: dict, flow_max: float = 1.0) -> Figure:
    """Fig. 5C: divergence from the clean prediction against noise scale; force (and flow) panels per scale."""
    scales, modalities = numbers["scales"], list(numbers["divergence"])
    n_ex = len(numbers["examples"])
    has_flow, has_force = "flow" in modalities, "force" in modalities
    rows_per_example = int(has_force) + int(has_flow)
    fig = Figure(figsize=(2.4 * (len(scales) + 1), 3.0 + 2.1 * n_ex * rows_per_example), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[3.0, max(0.1, 2.1 * n_ex * rows_per_example)])
    axes = top.subplots(1, len(modalities), squeeze=False)[0]
    for ax, m in zip(axes, modalities):
        ax.plot(scales, numbers["divergence"][m], "o-", label="divergence from clean")
        ax.plot(scales, numbers["rmse"][m], "s--", label="error to s(t+1)")
        ax.set(title=m, xlabel="noise scale [x latent std]", ylabel=f"RMSE [{numbers['units'][m]}]")
    axes[0].legend(fontsize=7)
    top.suptitle("synthetic observations: white noise on the encoded latent, action held")
    if rows_per_example == 0:
        return fig
    grid = bottom.subplots(n_ex * rows_per_example, len(scales) + 1, squeeze=False)
    for e, ex in enumerate(numbers["examples"]):
        row = e * rows_per_example
        if has_force:
            true = _arr(panels["true"]["force"][e])
            preds = [_arr(p["force"][e]) for p in panels["pred"]]
            ymax = max(true.max(), max(p.max() for p in preds), 1e-3) * 1.1
            links = np.arange(len(true))
            for k, (ax, f) in enumerate(zip(grid[row], [*preds, true])):
                ax.bar(links, f, color="tab:gray" if k == len(preds) else "tab:blue", width=0.8)
                ax.set_ylim(min(0, min(p.min() for p in preds)), ymax)
                ax.set_xticks([])
                ax.set_title(f"#{ex['index']} " + ("true" if k == len(preds) else f"scale {scales[k]:g}"), fontsize=8)
            grid[row, 0].set_ylabel("force per link [N]", fontsize=8)
            row += 1
        if has_flow:
            flows = [p["flow"][e] for p in panels["pred"]] + [panels["true"]["flow"][e]]
            for k, (ax, f) in enumerate(zip(grid[row], flows)):
                ax.imshow(_flow_rgb(f, flow_max))
                ax.set_axis_off()
                ax.set_title(("true" if k == len(flows) - 1 else f"scale {scales[k]:g}") + " flow", fontsize=8)
    return fig


def _grid_labels(ax, r: int, c: int, col_vals, row_vals) -> None:
    """The action values on the outer panels of an action grid: columns below the bottom row, rows at the left."""
    if r == 0:
        ax.set_xlabel(f"{col_vals[c]:+.3g}", fontsize=7)
    if c == 0:
        ax.set_ylabel(f"{row_vals[r]:+.3g}", fontsize=7)


def synthetic_actions_figure(numbers: dict, panels: dict, flow_max: float = 1.0) -> Figure:
    """Fig. 5D: the predicted force (and flow) for every action of the grid, one observation held."""
    g = numbers["grid"]
    col_name, row_name = numbers["columns"], numbers["rows"]
    col_vals, row_vals = numbers["values"][col_name], numbers["values"][row_name]
    has_flow, has_force, has_sweep = "flow" in panels, "force" in panels, "sweeps" in numbers
    n_blocks = int(has_force) + int(has_flow)
    fig = Figure(figsize=(5.2 * max(1, n_blocks) + 4.2, 5.4), layout="constrained")
    subs = fig.subfigures(1, n_blocks + 1, width_ratios=[5.2] * n_blocks + [4.2], squeeze=False)[0]
    b = 0
    if has_force:
        force = _arr(panels["force"])
        axes = subs[b].subplots(g, g, sharex=True, sharey=True)
        links = np.arange(force.shape[-1])
        top = max(force.max() * 1.1, 1e-3)
        for r in range(g):
            for c in range(g):
                ax = axes[g - 1 - r, c]  # larger row values drawn higher
                ax.bar(links, force[r, c], width=0.9, color="tab:blue")
                ax.set_ylim(min(0, force.min()), top)
                ax.set_xticks([])
                ax.tick_params(labelsize=6)
                _grid_labels(ax, r, c, col_vals, row_vals)
        subs[b].suptitle(f"predicted force per link [N]; columns {col_name}, rows {row_name}", fontsize=9)
        b += 1
    if has_flow:
        axes = subs[b].subplots(g, g)
        for r in range(g):
            for c in range(g):
                ax = axes[g - 1 - r, c]
                ax.imshow(_flow_rgb(panels["flow"][r][c], flow_max))
                ax.set_xticks([])
                ax.set_yticks([])
                _grid_labels(ax, r, c, col_vals, row_vals)
        subs[b].suptitle(f"predicted flow (saturation {flow_max:.2g} px)", fontsize=9)
    side = subs[-1].subplots(2, 1)
    if has_force:
        total = _arr(numbers["total_force"])
        im = side[0].imshow(total, origin="lower", aspect="auto", cmap="viridis",
                            extent=[col_vals[0], col_vals[-1], row_vals[0], row_vals[-1]])
        subs[-1].colorbar(im, ax=side[0], label="total force [N]")
        side[0].plot(numbers["true_action"][col_name], numbers["true_action"][row_name], "rx", label="true action")
        side[0].set(xlabel=f"{col_name}", ylabel=f"{row_name}", title="total predicted force")
        side[0].legend(fontsize=7)
    else:
        side[0].set_axis_off()
    if has_sweep:
        lim = 0.0
        for i, (name, s) in enumerate(numbers["sweeps"].items()):
            gain = s["gain"]
            side[1].plot(s["values"], s["delta"], "o-", color=f"C{i}",
                         label=f"{name}: gain {gain:.2f}" if gain is not None else name)
            lim = max(lim, np.abs(_arr(s["values"])).max())
        side[1].plot([-lim, lim], [-lim, lim], "k:", lw=1, label="identity")
        side[1].set(xlabel="commanded change (swept alone)", ylabel="predicted joint change", title="arm response")
        side[1].legend(fontsize=7)
    else:
        side[1].set_axis_off()
    fig.suptitle(f"synthetic actions: observation #{numbers['index']} (episode {numbers['episode']}, "
                 f"step {numbers['step']}) held")
    return fig


def rollouts_figure(numbers: dict, panels: dict) -> Figure:
    """Fig. 5E: error against horizon for closed-loop rollouts, one-step prediction and persistence."""
    modalities = list(numbers["rmse"]["rollout"])
    k = np.arange(1, numbers["horizon"] + 1)
    frames = panels.get("frames")
    n_cols = len(modalities) + int("force_window" in panels)
    fig = Figure(figsize=(3.8 * n_cols, 3.6 + (3.6 if frames is not None else 0)), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[3.6, 3.6 if frames is not None else 0.01])
    axes = top.subplots(1, n_cols, squeeze=False)[0]
    styles = {"rollout": ("o-", "tab:red", "closed loop"), "onestep": ("s--", "tab:blue", "one-step"),
              "persistence": ("^:", "tab:gray", "persistence s(t+k)=s(t)")}
    for ax, m in zip(axes, modalities):
        for kind, (fmt, color, label) in styles.items():
            ax.plot(k, numbers["rmse"][kind][m], fmt, color=color, label=label)
        ax.set(title=m, xlabel="horizon k", ylabel=f"RMSE [{numbers['units'][m]}]", xticks=k)
    axes[0].legend(fontsize=7)
    if "force_window" in panels:
        w, ax = panels["force_window"], axes[-1]
        ax.plot(k, _arr(w["true"]), "k-", label="true")
        ax.plot(k, _arr(w["rollout"]), "o-", color="tab:red", label="closed loop")
        ax.plot(k, _arr(w["onestep"]), "s--", color="tab:blue", label="one-step")
        ax.axhline(float(_arr(w["start"])), color="tab:gray", ls=":", label="persistence")
        ax.set(title=f"window from #{w['index']}", xlabel="horizon k", ylabel="total force [N]", xticks=k)
        ax.legend(fontsize=7)
    fed_back = ", ".join(numbers["fed_back"]) or "nothing"
    top.suptitle(f"feedback loop over {numbers['n_windows']} windows; fed back: {fed_back}")
    if frames is not None:
        n = len(frames["true"])
        grid = bottom.subplots(2, n + 1, squeeze=False)
        grid[0, 0].imshow(_image(frames["first"]))
        grid[0, 0].set_title("frame t", fontsize=8)
        grid[1, 0].set_axis_off()
        for i in range(n):
            grid[0, i + 1].imshow(_image(frames["true"][i]))
            grid[0, i + 1].set_title(f"true t+{i + 1}", fontsize=8)
            grid[1, i + 1].imshow(_image(frames["fed_back"][i]))
            grid[1, i + 1].set_title(f"input t+{i + 1} ({frames.get('label', 'fed back')})", fontsize=8)
        for ax in grid.flat:
            ax.set_xticks([])
            ax.set_yticks([])
    return fig


def importance_figure(numbers: dict) -> Figure:
    """Heat maps (groups x outputs) of permutation and gradient x input importance, each column scaled by its max."""
    groups, columns = numbers["groups"], numbers["columns"]
    fig = Figure(figsize=(2.0 + 0.42 * len(columns) * 2, 1.2 + 0.26 * len(groups)), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    methods = (("permutation", "permutation (RMSE increase)"), ("gradient", "gradient x input"))
    for ax, (method, title) in zip(axes, methods):
        mat = np.array([[numbers[method][g][c] for c in columns] for g in groups], float)
        scale = np.abs(mat).max(axis=0)
        rel = np.divide(mat, scale, out=np.zeros_like(mat), where=scale > 0)
        im = ax.imshow(rel, cmap="magma", norm=Normalize(0, 1), aspect="auto")
        ax.set_xticks(range(len(columns)), columns, rotation=90, fontsize=7)
        ax.set_title(title, fontsize=9)
    axes[0].set_yticks(range(len(groups)), groups, fontsize=7)
    for label, g in zip(axes[0].get_yticklabels(), groups):
        if not numbers["visible"][g]:
            label.set_color("lightgray")
    fig.colorbar(im, ax=axes, label="importance / column max (negatives clipped)", shrink=0.6)
    fig.suptitle(f"feature importance (inputs: {', '.join(numbers['inputs'])}; grey: not seen by the model)",
                 fontsize=9)
    return fig
