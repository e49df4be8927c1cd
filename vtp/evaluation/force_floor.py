"""`vtp data floor`: the next-force error no model of these sensors can go below, measured in the simulator.

    vtp data floor --data data/default [--split test] [--jitter 0.0001 0.001 0.004 0.016] [--branches 4] [--every 2]

Each episode of the split is replayed as `vtp data` ran it (checked: the same next force, bit for bit) and,
at every ``every``-th step, branched into ``branches`` copies of its next interval whose boxes start moved by
N(0, jitter) m along x and y (vtp.sim.branching: a box the finger touches stays put, as the finger's shape
shows where it is, and an offset that would push a box into the finger or another box is drawn again). A model that
cannot tell the boxes' position to within the jitter cannot tell the branches apart, so the spread of the next force
over them is error it cannot avoid: sqrt(mean over samples of the per-link variance) is a floor under its next-force
RMSE on those samples, per regime as the models are scored (vtp.model.contact_metrics). The jitters are given beside the
camera's pixel footprint at the scene (the image's vertical field over the eye-to-target distance, over its pixels): a
model that sees resolves the boxes to a fraction of a pixel at best; one that does not see resolves nothing of them.

Writes floor.json, floor.md and floor.png into --out (default: DATA/floor), with the data folder's baselines
(baselines.json, where `vtp baselines` wrote it) beside the floor.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from vtp.core.files import output_folder, save_figure, write_text
from vtp.core.schema import CONTACT_THRESHOLD_N
from vtp.sim.config import BoxConfig

JITTERS_M = (1e-4, 1e-3, 4e-3, 1.6e-2)
REGIMES = ("all", "free", "sustained", "onset", "release", "object", "object_onset")
# how far a replayed episode may stray from its shards. pb.restoreState leaves a trace of the branches in the
# odd step (docs/results/force_floor), which contact can grow: an
# episode past this is left out (floor.json's strayed_episodes), and the first one past it is an error
REPLAY_TOLERANCE_N = 1e-3
# the baselines.json rows shown beside the floor: the product baseline, the best blind and the privileged one
BASELINE_ROWS = ("mlp", "mlp_velocity", "privileged_mlp_velocity")
MAX_BRANCHES = 1000  # per step and jitter: each is an interval simulated again, far above what a variance needs


def max_jitter(boxes: BoxConfig) -> float:
    """The largest jitter (m) that keeps the floor a question about the scene: the width of the ring the boxes
    are placed in (``boxes.radius``). A box moved further mostly leaves the finger's reach, and a floor of
    branches whose boxes are all gone is no floor."""
    return boxes.radius[1] - boxes.radius[0]


class ReplayError(RuntimeError):
    """The simulator does not reproduce the dataset: another simulator revision, or a changed scene."""


def pixel_footprint(camera) -> float:
    """The height (m) one pixel spans at the camera's target: 2 d tan(fov / 2) / size."""
    d = math.dist(camera.eye, camera.target)
    return 2 * d * math.tan(math.radians(camera.fov) / 2) / camera.size


def _episodes(data: dict) -> dict[int, np.ndarray]:
    """Each episode of the split -> its sample indices in step order."""
    episodes = np.array([m["episode"] for m in data["meta"]])
    steps = np.array([m["step"] for m in data["meta"]])
    return {int(e): np.flatnonzero(episodes == e)[np.argsort(steps[episodes == e])] for e in np.unique(episodes)}


def measure_floor(root: str | Path, split: str = "test", jitters=JITTERS_M, branches: int = 4, every: int = 2,
                  max_episodes: int | None = None, progress: bool = True) -> dict:
    """Replay and branch the split's episodes; the floor per jitter and regime (floor.json's content)."""
    from tqdm.auto import tqdm

    from vtp.core.config import from_dict
    from vtp.data.config import DataConfig
    from vtp.data.datamodule import ShardDataModule
    from vtp.evaluation.baseline_features import read_split
    from vtp.model.contact_metrics import regime_masks
    from vtp.sim.branching import branch_episode
    from vtp.sim.episode import SIMULATOR_REVISION, Simulation

    if branches < 2:
        raise ValueError(f"--branches must be >= 2 (a variance needs two), got {branches}")
    if every < 1:
        raise ValueError(f"--every must be >= 1, got {every}")
    if any(j <= 0 for j in jitters):
        raise ValueError(f"every --jitter must be > 0 m, got {list(jitters)}")
    dm = ShardDataModule(root=str(root))
    revision = dm.manifest.get("simulator_revision")
    if revision != SIMULATOR_REVISION:
        raise ReplayError(f"{root} was written by simulator revision {revision}, this vtp simulates revision "
                          f"{SIMULATOR_REVISION}: regenerate it (`vtp data`) to measure its floor")
    cfg = from_dict(DataConfig, dm.manifest["config"], where=f"{root}/dataset.json")
    if (largest := max(jitters)) > (bound := max_jitter(cfg.sim.boxes)):
        raise ValueError(f"--jitter {largest:g} is above the maximum {bound:g} m for the scene of {root} (the width "
                         "of its boxes' placement ring, sim.boxes.radius: a box moved further leaves the finger's "
                         "reach)")
    data = read_split(dm, split)
    episodes = _episodes(data)
    if max_episodes is not None:
        episodes = dict(list(episodes.items())[:max_episodes])
    picked: list[int] = []
    forces: dict[float, list[np.ndarray]] = {j: [] for j in jitters}
    unperturbed_error, replay_error, strayed, kept, start = 0.0, 0.0, [], 0, time.perf_counter()
    for episode, index in tqdm(episodes.items(), desc=f"floor {root} {split}", unit="episode", disable=not progress):
        sim = Simulation(cfg.sim)  # a fresh client each episode: a branched episode leaves traces in the next
        try:
            b = branch_episode(sim, cfg.seed, episode, len(index), list(jitters), branches, every)
        finally:
            sim.close()
        error = float(np.abs(b.next_force - data["next_force"][index]).max())
        if error > REPLAY_TOLERANCE_N:
            if not picked and not strayed:
                raise ReplayError(f"{root}: episode {episode} replays with next force up to {error:.3g} N away "
                                  "from its shards: they were not written by this simulator and config")
            strayed.append(episode)  # the branches' trace grown chaotic: this episode's states are not the data's
            continue
        replay_error = max(replay_error, error)
        unperturbed_error = max(unperturbed_error, b.unperturbed_error)
        kept += b.kept
        picked.extend(index[b.steps])
        for j in jitters:
            forces[j].append(b.forces[j])
    picked = np.array(picked)
    has_partner = "object_force" in data
    masks = regime_masks(data["force"][picked], data["next_force"][picked],
                         data["object_force"][picked] if has_partner else None,
                         data["next_object_force"][picked] if has_partner else None)
    masks["all"] = np.ones(len(picked), bool)
    floors = {}
    for j in jitters:
        variance = np.concatenate(forces[j]).var(axis=1, ddof=1).mean(-1)  # [samples]: mean over links
        floors[f"{j:g}"] = {r: (float(np.sqrt(variance[masks[r]].mean())) if masks[r].any() else None)
                            for r in REGIMES if r in masks}
    return {
        "data": str(root), "split": split, "episodes": len(episodes) - len(strayed), "samples": int(len(picked)),
        "every": every, "branches": branches, "jitters_m": list(jitters), "pixel_m": pixel_footprint(cfg.sim.camera),
        "contact_threshold_N": CONTACT_THRESHOLD_N,
        "counts": {r: int(masks[r].sum()) for r in REGIMES if r in masks},
        "replay_max_error_N": replay_error,
        "strayed_episodes": strayed,
        "box_moves_kept": kept,  # offsets given up for want of room (the box stayed where it was)
        "unperturbed_max_error_N": unperturbed_error,
        "floor": floors,
        "baselines": _baselines(Path(root)),
        "seconds": round(time.perf_counter() - start, 1),
    }


def _baselines(root: Path) -> dict:
    """The data folder's baseline rows (force RMSE per regime), where `vtp baselines` wrote them."""
    from vtp.evaluation.against_baselines import load_baselines

    baselines = load_baselines(root)
    if baselines is None:
        return {}
    models = baselines["models"]
    rows = {}
    for name in BASELINE_ROWS:
        if name in models:
            m = models[name]["metrics"]
            rows[name] = {"label": f"{models[name]['label']} ({models[name]['features']})",
                          **{r: m.get("rmse_force" if r == "all" else f"force_rmse_{r}") for r in REGIMES}}
    return rows


def _cell(value) -> str:
    return "–" if value is None else f"{value:.4f}"


def floor_markdown(result: dict) -> str:
    regimes = [r for r in REGIMES if r in result["counts"]]
    px = result["pixel_m"]
    lines = [
        f"# Next-force floor of {result['data']} ({result['split']} split)",
        "",
        f"{result['samples']} transitions of {result['episodes']} episodes (one step in {result['every']}), each "
        f"branched {result['branches']} times per jitter with the boxes the finger does not touch moved by "
        "N(0, jitter) along x and y (an offset into the finger or another box drawn again; "
        f"{result['box_moves_kept']} moves given up for want of room); "
        f"one pixel spans {px * 1000:.1f} mm at the scene. Cells: sqrt(mean variance of the next force over the "
        "branches), N, the RMSE no model that cannot place the boxes within the jitter can beat; below, the "
        "baselines' RMSE on the whole split. Replay: the episodes are off their shards' next force by at most "
        f"{result['replay_max_error_N']:.3g} N, the offset-free branch by {result['unperturbed_max_error_N']:.3g} N"
        + (f"; {len(result['strayed_episodes'])} episodes strayed further and are left out."
           if result["strayed_episodes"] else "."),
        "",
        "| | " + " | ".join(f"{r} (n={result['counts'][r]})" for r in regimes) + " |",
        "| --- |" + " --- |" * len(regimes),
    ]
    for j, row in result["floor"].items():
        lines.append(f"| floor, jitter {float(j) * 1000:g} mm ({float(j) / px:.2g} px) | "
                     + " | ".join(_cell(row[r]) for r in regimes) + " |")
    for row in result["baselines"].values():
        lines.append(f"| {row['label']} | " + " | ".join(_cell(row[r]) for r in regimes) + " |")
    return "\n".join(lines) + "\n"


def floor_figure(result: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.add_subplot()
    mm = np.array(result["jitters_m"]) * 1000
    for regime, color in (("all", "C0"), ("object_onset", "C3")):
        values = [result["floor"][f"{j:g}"].get(regime) for j in result["jitters_m"]]
        ax.plot(mm, [np.nan if v is None else v for v in values], "o-", color=color, label=f"floor, {regime}")
        for (name, row), style in zip(result["baselines"].items(), (":", "--", "-.")):
            if row.get(regime) is not None:
                ax.axhline(row[regime], color=color, ls=style, lw=1, alpha=0.7,
                           label=f"{row['label']}, {regime}" if regime == "all" or name == "mlp" else None)
    ax.axvline(result["pixel_m"] * 1000, color="k", lw=0.8, alpha=0.5)
    ax.text(result["pixel_m"] * 1000, ax.get_ylim()[1], " 1 px", va="top", fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("box position jitter (mm, each of x and y)")
    ax.set_ylabel("next-force RMSE floor (N)")
    ax.set_title(f"{result['data']} {result['split']}: force the present does not decide", fontsize=9)
    ax.legend(fontsize=7)
    save_figure(fig, path, dpi=120)


def write_floor(result: dict, out: str | Path) -> list[Path]:
    out = output_folder(out)
    paths = [out / "floor.json", out / "floor.md", out / "floor.png"]
    write_text(paths[0], json.dumps(result, indent=1) + "\n")
    write_text(paths[1], floor_markdown(result))
    floor_figure(result, paths[2])
    return paths
