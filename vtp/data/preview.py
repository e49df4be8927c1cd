"""A picture of one episode, to see that the data is right: frames, flow (HSV wheel), force per sensor.

The axes speak of the robot the data hold: time in steps of its control rate (dataset.json's), the force sensors
by the names its layout gives them. A panel the robot has no sensor for is left out; a robot without force
sensors shows its proprioception over the episode instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from vtp.core.filenames import DATASET_MANIFEST
from vtp.core.files import refuse_input, save_figure
from vtp.core.flow_colours import flow_to_rgb
from vtp.core.layout import Layout
from vtp.core.modalities import unit_text
from vtp.core.schema import parse_sample_key
from vtp.data.dataset_layout import layout_of
from vtp.data.integrity import read_manifest
from vtp.data.shard_reader import NpyDecoder, read_samples

FLOW_SCALE_PX = 4.0  # fixed colour-wheel scale, so that frames and datasets compare
MAX_TICKS = 24  # sensor names on the force panel's axis; beyond, every k-th


def control_hz(manifest: dict) -> float | None:
    """The rate of a dataset's samples (Hz) as its dataset.json records it: an import's or a DatasetWriter's
    ``control_hz``, or our simulator's ``log_hz`` in the config it records; None where it records neither."""
    rate = manifest.get("control_hz")
    if rate is None:
        rate = ((manifest.get("config") or {}).get("sim") or {}).get("log_hz")
    valid = isinstance(rate, (int, float)) and not isinstance(rate, bool) and rate > 0
    return float(rate) if valid else None


@dataclass(frozen=True)
class AxisLabels:
    """What the preview's time and sensor axes say.

    Attributes:
        time: the time axis's label: the step and its duration at the data's control rate.
        sensors: the force sensors' names, bottom to top ([] for a robot without).
        sensor_axis: the force panel's label of the sensor axis.
    """

    time: str
    sensors: list[str]
    sensor_axis: str


def axis_labels(manifest: dict, layout: Layout) -> AxisLabels:
    """The preview's axis labels for the dataset of ``manifest`` (its dataset.json) and ``layout``."""
    hz = control_hz(manifest)
    time = f"step ({1 / hz:.3g} s at {hz:g} Hz)" if hz else "step (dataset.json records no control rate)"
    return AxisLabels(time, layout.channel_names("force"), f"force sensor of {layout.robot or 'the robot'}")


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
    manifest = read_manifest(root)
    layout = layout_of(manifest, str(root / DATASET_MANIFEST))
    labels = axis_labels(manifest, layout)
    samples = read_episode(root, split, episode)
    picks = np.linspace(0, len(samples) - 1, min(frames, len(samples))).round().astype(int)
    images = [key for key in ("rgb", "flow") if key in samples[0]]
    fig = Figure(figsize=(1.4 * max(len(picks), 4), 2.1 * len(images) + 2.0), layout="constrained")
    grid = fig.add_gridspec(len(images) + 1, len(picks), height_ratios=[1] * len(images) + [1.3])
    for row, key in enumerate(images):
        for col, t in enumerate(picks):
            ax = fig.add_subplot(grid[row, col])
            ax.imshow(samples[t]["rgb"] if key == "rgb" else flow_to_rgb(samples[t]["flow"].astype(np.float32),
                                                                            FLOW_SCALE_PX))
            ax.axis("off")
            if key == "rgb":
                ax.set_title(f"t={t}", fontsize=8)
            elif col == 0:
                ax.set_title(f"flow (full colour = {FLOW_SCALE_PX:g} px)", fontsize=8, loc="left")
    ax = fig.add_subplot(grid[len(images), :])
    if "force" in samples[0]:
        force = np.array([s["force"] for s in samples])
        im = ax.imshow(force.T, aspect="auto", cmap="magma", origin="lower", interpolation="nearest")
        every = -(-len(labels.sensors) // MAX_TICKS)
        ax.set_yticks(range(0, len(labels.sensors), every), labels.sensors[::every], fontsize=6)
        ax.set_ylabel(labels.sensor_axis)
        fig.colorbar(im, ax=ax, label="normal force [N]")
    else:  # no force sensor: the proprioception, each channel in its unit
        proprio = np.array([s["proprio"] for s in samples])
        for i, name in enumerate(layout.channel_names("proprio")):
            ax.plot(proprio[:, i], label=f"{name} [{unit_text('proprio', layout, i)}]")
        ax.legend(fontsize=6, ncol=4)
        ax.set_ylabel("proprioception")
    ax.set_xlabel(labels.time)
    for t in picks:
        ax.axvline(t, color="w" if "force" in samples[0] else "0.7", lw=0.5, alpha=0.5)
    out = Path(out) if out else root / "preview.png"
    refuse_input(out, [("the dataset's dataset.json", root / DATASET_MANIFEST),
                       *((f"shard {p.name} of the dataset", p) for p in root.glob("*.tar"))])
    return save_figure(fig, out, dpi=110)
