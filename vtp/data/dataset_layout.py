"""A dataset's layout (vtp.core.layout) as its dataset.json records it, under ``modalities``."""

from __future__ import annotations

from collections.abc import Mapping

from vtp.core.layout import Layout, LayoutError

MODALITIES_KEY = "modalities"  # dataset.json's entry holding the layout


def layout_of(manifest: Mapping, where: str = "dataset.json") -> Layout:
    """The layout of the dataset whose dataset.json is ``manifest``.

    Args:
        manifest: the dataset.json.
        where: what an error line names (the file).

    Returns:
        The layout its ``modalities`` record.

    Raises:
        LayoutError: ``modalities`` missing (a dataset of a vtp before 0.1.0, which vtp.data.integrity.read_manifest
            refuses first) or describing no layout, naming ``where``.
    """
    if MODALITIES_KEY not in manifest:
        raise LayoutError(f"{where}: records no {MODALITIES_KEY!r} (the robot's layout): a dataset of an older vtp "
                          "or not of vtp's; regenerate it with `vtp data`")
    return Layout.from_json(manifest[MODALITIES_KEY], f"{where}: {MODALITIES_KEY}")
