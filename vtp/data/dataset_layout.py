"""A dataset's layout (vtp.core.layout) as its dataset.json records it, or as an older one implies it.

dataset.json records the layout under ``modalities``. A dataset written before vtp recorded it was written by
our simulator: its layout is the simulated finger's, of the link count and image size its ``keys`` show.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

from vtp.core.layout import Layout, LayoutError
from vtp.sim.layout import finger_layout

MODALITIES_KEY = "modalities"  # dataset.json's entry holding the layout


def layout_of(manifest: Mapping, where: str = "dataset.json") -> Layout:
    """The layout of the dataset whose dataset.json is ``manifest``; LayoutError naming ``where`` if its
    ``modalities`` (or, for an older dataset, its ``keys``) describe none."""
    if MODALITIES_KEY in manifest:
        return Layout.from_json(manifest[MODALITIES_KEY], f"{where}: {MODALITIES_KEY}")
    keys = manifest.get("keys") or {}
    try:
        links = int(keys["force.npy"]["shape"][0])
        size = int(keys["rgb.npy"]["shape"][0])
    except (KeyError, TypeError, IndexError, ValueError):
        raise LayoutError(f"{where}: records neither {MODALITIES_KEY!r} nor the simulator's keys (force.npy, "
                          "rgb.npy): it was not written by vtp") from None
    layout = finger_layout(links, size)
    return layout if "object_force.npy" in keys else replace(layout, partner=False)  # schema 1: no contact partner
