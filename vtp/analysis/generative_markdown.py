"""report.md of `vtp analyze generative`: the probes' numbers as markdown sections."""

from __future__ import annotations

from vtp.analysis.importance import importance_markdown, top_groups

TITLES = {
    "sampling_stability": "A. Sampling stability (Fig. 5A)",
    "action_probes": "B. Null and random actions (Fig. 5B)",
    "synthetic_observations": "C. Synthetic observations (Fig. 5C)",
    "synthetic_actions": "D. Synthetic actions (Fig. 5D)",
    "rollouts": "E. Feedback loop (Fig. 5E)",
    "feature_importance": "F. Feature importance",
}


def _f(v, digits: int = 4) -> str:
    return "–" if v is None else f"{v:.{digits}g}"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "| " + " | ".join(["---"] + ["---:"] * (len(head) - 1)) + " |",
            *["| " + " | ".join(r) + " |" for r in rows]]


def importance_page(numbers: dict) -> str:
    return "\n".join([
        "# Feature importance, full table", "",
        "Per output column: `perm` = increase in RMSE when the group is shuffled across samples (physical units: "
        "N, rad/m, px), `grad` = mean over samples of the group's summed |grad x input| (same units). "
        "(unseen) marks groups of a modality the model does not take as input: zero by construction.", "",
        importance_markdown(numbers), "",
    ])


def _section_sampling(r: dict) -> list[str]:
    lines = []
    for label, res in r["models"].items():
        ns = res["n_samples"]
        rows = [[m, _f(v["rmse_mean_latent"]), *[_f(x) for x in v["rmse_avg_of_n"]],
                 f"{_f(v['rmse_single_draw'])} ± {_f(v['rmse_single_draw_std'], 2)}", _f(v["spread_std"])]
                for m, v in res["modalities"].items()]
        lines += [f"**{label}** (mean posterior std {_f(res['posterior_std_mean'], 3)}):", "",
                  *_table(["modality", "mean latent", *[f"n={n}" for n in ns], "one draw", "std across draws"], rows), ""]
    return lines


def _section_actions(r: dict) -> list[str]:
    mods = list(r["rmse"]["true"])
    rows = [[c, *[f"{_f(r['rmse'][c][m])} ({_f(r['rmse_change_percent'][c][m], 3)}%)" for m in mods],
             *[_f(r["distance_to_input"][c][m]) for m in mods],
             *([", ".join(_f(v, 3) for v in r["arm_distance_to_input"][c].values()), _f(r["arm_distance_to_input_in_std"][c], 3)]
               if "arm_distance_to_input" in r else [])]
            for c in r["conditions"]]
    ref = r["reference"]
    rows.append(["truth s(t+1)", *["–"] * len(mods), *[_f(ref["truth_distance_to_input"][m]) for m in mods],
                 *([", ".join(_f(v, 3) for v in ref["truth_arm_distance_to_input"].values()),
                    _f(ref["truth_arm_distance_to_input_in_std"], 3)] if "arm_distance_to_input" in r else [])])
    head = ["action", *[f"RMSE {m} (change)" for m in mods], *[f"dist. to s(t) {m}" for m in mods],
            *([f"dist. {', '.join(r['arm_joints'])} ({', '.join(r['arm_units'])})", "dist. arm (data std)"]
              if "arm_distance_to_input" in r else [])]
    return ["Null action = zero physical change (normalised); shuffled = the split's actions permuted; gaussian = "
            "the data's mean and std. Distance to s(t): RMSE of the prediction to the input state (flow: to no motion).", "",
            *_table(head, rows), ""]


def _section_observations(r: dict) -> list[str]:
    mods = list(r["divergence"])
    rows = [[_f(s, 3), *[_f(r["divergence"][m][i]) for m in mods], *[_f(r["rmse"][m][i]) for m in mods]]
            for i, s in enumerate(r["scales"])]
    return [f"Noise eps·scale·latent_std added to the encoded mean (latent std over the split, mean {_f(r['latent_std_mean'], 3)}), "
            "true action held. Divergence = RMSE to the clean prediction.", "",
            *_table(["scale", *[f"divergence {m}" for m in mods], *[f"RMSE {m}" for m in mods]], rows), ""]


def _section_synthetic_actions(r: dict) -> list[str]:
    lines = [f"Observation #{r['index']} (episode {r['episode']}, step {r['step']}) held; grid over {r['columns']} x {r['rows']} "
             f"({r['grid']}x{r['grid']}, split min..max), other component at the split median; its true action: "
             + ", ".join(f"{k} {_f(v, 3)}" for k, v in r["true_action"].items()) + "."]
    if "total_force" in r:
        flat = [v for row in r["total_force"] for v in row]
        lines.append(f"Predicted total force over the grid: {_f(min(flat), 3)} .. {_f(max(flat), 3)} N "
                     f"(true total force at t+1 for the true action: {_f(sum(r['true_next_force']), 3)} N).")
    if "flow_rms" in r:
        flat = [v for row in r["flow_rms"] for v in row]
        lines.append(f"Predicted flow RMS over the grid: {_f(min(flat), 3)} .. {_f(max(flat), 3)} px.")
    lines.append("")
    if "sweeps" in r:
        rows = [[name, _f(s["gain"], 3), _f(s["data_gain"], 3)] for name, s in r["sweeps"].items()]
        lines += ["Each component swept alone: slope of the predicted joint change against the commanded change "
                  "(1 = the arm follows the command), beside the same slope in the data:", "",
                  *_table(["action", "predicted gain", "data gain"], rows), ""]
    return lines


def _section_rollouts(r: dict) -> list[str]:
    mods = list(r["rmse"]["rollout"])
    rows = [[str(k + 1), *[f"{_f(r['rmse']['rollout'][m][k])} / {_f(r['rmse']['onestep'][m][k])} / {_f(r['rmse']['persistence'][m][k])}"
                           for m in mods]] for k in range(r["horizon"])]
    lines = [f"{r['n_windows']} windows of {r['horizon']} consecutive steps; fed back: {', '.join(r['fed_back']) or 'nothing'}"
             + (f"; vision without flow output: {r['vision_feedback']} frame" if "vision" not in r["fed_back"] else "") + ".",
             "Cells: closed loop / one-step / persistence RMSE.", "",
             *_table(["k", *mods], rows), ""]
    if "feedback_mismatch" in r:
        lines.append(f"Data check: max |next_proprio(t) - proprio(t+1)| over the windows = {_f(r['feedback_mismatch'], 3)} (standardised).")
    if "vision_rmse" in r and "vision" in r["fed_back"]:
        v = r["vision_rmse"]
        lines.append("Frames fed back (frame t warped by the predicted flow) vs the true frames t+1.., RMSE in [0, 1]: "
                     + ", ".join(_f(x, 3) for x in v["fed_back"]) + "; the first frame held instead: "
                     + ", ".join(_f(x, 3) for x in v["first_frame"]) + ".")
    return [*lines, ""]


def _section_importance(r: dict) -> list[str]:
    cols = [c for c in ("force (all)", "proprio", "flow") if c in r["columns"]]
    rows = [[g if r["visible"][g] else f"{g} (unseen)", *[_f(r["permutation"][g][c], 3) for c in cols],
             *[_f(r["gradient"][g][c], 3) for c in cols]] for g in r["groups"]]
    tops = [f"- {c}: " + ", ".join(f"{g} ({_f(v, 3)})" for g, v in top_groups(r, c)) for c in cols]
    return [f"perm: increase in RMSE when the group is shuffled across the {r['n_inputs']} samples ({r['n_repeats']} seeded "
            f"repeats). grad: mean over {r['gradient_samples']} samples of |sum over the group of dy/dx * x| (x standardised, so "
            "the group's first-order contribution relative to the data mean; for the image a signed sum over its pixels, "
            "which cancels where pixels pull in opposite directions). Physical units (N; rad and m; px). Heat map: each column "
            "scaled by its max. Per-link columns: [importance.md](importance.md), [feature_importance.json](feature_importance.json).",
            "", "Top groups by permutation importance:", *tops, "",
            *_table(["group", *[f"perm {c}" for c in cols], *[f"grad {c}" for c in cols]], rows), ""]


SECTIONS = {
    "sampling_stability": _section_sampling, "action_probes": _section_actions,
    "synthetic_observations": _section_observations, "synthetic_actions": _section_synthetic_actions,
    "rollouts": _section_rollouts, "feature_importance": _section_importance,
}


def report_markdown(summary: dict) -> str:
    s, sec = summary, summary["seconds"]
    model = s["model"]
    lines = [
        "# Generative properties (paper, Fig. 5) and feature importance", "",
        f"- checkpoint: `{s['checkpoints'][0]}`" + (f" (sampling stability also: {', '.join(f'`{c}`' for c in s['checkpoints'][1:])})"
                                                  if len(s["checkpoints"]) > 1 else ""),
        f"- model: {', '.join(model['inputs'])} -> {', '.join(model['outputs'])}, latent {model['latent_dim']}; "
        f"trained on {model['robot']}",
        f"- data: `{s['data']}`, split `{s['split']}`, {s['n_samples']} samples; seed {s['seed']}; horizon {s['horizon']}",
        f"- runtime: {sec['total']:.1f} s in all on {s['machine']['cpus']} CPU(s) ({s['machine']['torch_threads']} torch threads): "
        + ", ".join(f"{k} {v:.1f} s" for k, v in sec.items() if k != "total"),
        f"- units: proprioception rad and m (RMSE pooled over its {model['proprio_channels']} channels), force N, flow px; "
        "every prediction from the mean latent unless sampled.", "",
    ]
    for name in s["probes"]:
        lines += [f"## {TITLES[name]}", "", f"![{name}]({name}.png)", "", *SECTIONS[name](s["results"][name]),
                  f"Numbers: [{name}.json]({name}.json)", ""]
    return "\n".join(lines)
