"""A picture of one episode, to see that the data is right: frames, flow (HSV wheel), force per link."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from vtp.core.filenames import DATASET_MANIFEST
from vtp.core.files import refuse_input, save_figure
from vtp.core.flow_colours import flow_to_rgb
from vtp.core.schema import parse_sample_key
from vtp.data.integrity import read_manifest
from vtp.data.shard_reader import NpyDecoder, read_samples

FLOW_SCALE_PX = 4.0  # fixed colour-wheel scale, so that frames and datasets compare


def read_episode(root: Path, split: str, episode: int | None) -> list[dict]:
    manifest = read_manifest(root)
    episodes = manifest["splits"][split]["episodes"]
    episode = episodes[0] if episode is None else episode
    if episode not in episodes:
        raise ValueError(f"episode {episode} is not in the {split} split of {root} (it has {episodes[:10]}...)")
    npy, out = NpyDecoder(), []
    for shard in manifest["splits"][split]["shards"]:
        for raw in read_samples(root / shard):
            if parse_sample_key(raw["__key__"])[0] == episode:
                out.append({k[:-4]: np.array(npy(v)) for k, v in raw.items() if k.endswith(".npy")})
            elif out:
                return out
    return out


def write_preview(root: str | Path, out: str | Path | None = None, split: str = "val", episode: int | None = None,
                  frames: int = 10) -> Path:
    root = Path(root)
    samples = read_episode(root, split, episode)
    picks = np.linspace(0, len(samples) - 1, min(frames, len(samples))).round().astype(int)
    force = np.array([s["force"] for s in samples])
    fig = Figure(figsize=(1.4 * len(picks), 6.2), layout="constrained")
    grid = fig.add_gridspec(3, len(picks), height_ratios=[1, 1, 1.3])
    for col, t in enumerate(picks):
        ax = fig.add_subplot(grid[0, col])
        ax.imshow(samples[t]["rgb"])
        ax.set_title(f"t={t}", fontsize=8)
        ax.axis("off")
        ax = fig.add_subplot(grid[1, col])
        ax.imshow(flow_to_rgb(samples[t]["flow"].astype(np.float32), FLOW_SCALE_PX))
        ax.axis("off")
    fig.axes[1].set_title(f"flow (full colour = {FLOW_SCALE_PX:g} px)", fontsize=8, loc="left")
    ax = fig.add_subplot(grid[2, :])
    im = ax.imshow(force.T, aspect="auto", cmap="magma", origin="lower", interpolation="nearest")
    ax.set_xlabel("step (0.1 s)")
    ax.set_ylabel("finger link (base → tip)")
    fig.colorbar(im, ax=ax, label="normal force [N]")
    for t in picks:
        ax.axvline(t, color="w", lw=0.5, alpha=0.5)
    out = Path(out) if out else root / "preview.png"
    refuse_input(out, [("the dataset's dataset.json", root / DATASET_MANIFEST),
                       *((f"shard {p.name} of the dataset", p) for p in root.glob("*.tar"))])
    return save_figure(fig, out, dpi=110)
