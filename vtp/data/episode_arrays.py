"""One episode's arrays checked against a layout and turned into the shards' files, step by step.

What [`DatasetWriter`][vtp.data.dataset_writer.DatasetWriter] takes (its module's docstring): observations of T+1 steps
(or T steps with their ``next_`` arrays), the action and the flow of T transitions. The result holds, for
each file of a sample (``proprio.npy``, ``next_proprio.npy``, ...), its T rows in the stored dtype; images
centre-cropped and resized to the layout's size, the flow with them or computed from them.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from vtp.core.layout import Layout
from vtp.core.modalities import SPECS, ModalitySpec
from vtp.data.integrity import VALUE_LIMIT

FLOW_MODES = ("given", "farneback", "none")
FLOW = "flow"  # the optical flow's array, given or computed from the images (vtp.core.modalities: flow.npy)


def _stem(file: str) -> str:
    return file.removesuffix(".npy")


def _stored(layout: Layout) -> list[ModalitySpec]:
    """The specs of the modalities an episode of ``layout`` gives arrays of (a state at t; flow apart)."""
    return [s for s in SPECS.values() if s.file is not None and s.derive != "previous" and s.held(layout)]


def observed(layout: Layout) -> dict[str, ModalitySpec]:
    """array -> its spec, for the states at t and t+1 (each with its ``next_`` array): proprio, force, rgb, ..."""
    out = {_stem(s.file): s for s in _stored(layout) if s.next_file is not None}
    if layout.partner:
        out |= {key: s for s in _stored(layout) for key in s.partners if not key.startswith("next_")}
    return out


def at_t(layout: Layout) -> dict[str, ModalitySpec]:
    """array -> its spec, for the states at t only (the action, object_distance)."""
    return {_stem(s.file): s for s in _stored(layout) if s.next_file is None}


class EpisodeError(ValueError):
    """An episode's arrays do not fit the layout: one line naming the episode, the array and, where one, the step.

    Args:
        message: the line.
        array: the array's name (proprio, next_force, action, ...), kept as ``array``; None: no one array.
    """

    def __init__(self, message: str, array: str | None = None):
        super().__init__(message)
        self.array = array


def expected(layout: Layout, flow: str) -> dict[str, tuple[int, ...] | None]:
    """The arrays an episode of ``layout`` needs, with each step's shape (None: an image's, any size)."""
    out: dict[str, tuple[int, ...] | None] = {}
    for name, spec in {**observed(layout), **at_t(layout)}.items():
        out[name] = None if spec.image else (spec.size(layout),)
    if flow == "given":
        out[FLOW] = None
    return out


def episode_files(arrays: Mapping[str, np.ndarray], layout: Layout, flow: str, episode: int) -> dict[str, np.ndarray]:
    """The shards' files of one episode (file -> its T rows), from the arrays the writer takes; EpisodeError
    for an array that is missing, unknown, of another shape or length, or holds a value not finite."""
    wanted, pairs, single = expected(layout, flow), observed(layout), at_t(layout)
    known = set(wanted) | {f"next_{k}" for k in wanted if k in pairs}
    if unknown := sorted(set(arrays) - known):
        raise EpisodeError(f"episode {episode}: unknown array {unknown[0]!r}; this layout takes "
                           f"{', '.join(sorted(known))}", unknown[0])
    if missing := [k for k in wanted if k not in arrays]:
        raise EpisodeError(f"episode {episode}: no {missing[0]!r} array, which the layout holds "
                           f"({layout.describe()})", missing[0])
    action = _array(arrays["action"], "action", episode, wanted["action"])
    steps = len(action)
    if steps < 1:
        raise EpisodeError(f"episode {episode}: action has no row: an episode needs one transition or more", "action")
    files = {"action.npy": _floats(action, "action", episode)}
    for name in pairs:
        now, nxt = _pair(arrays, name, episode, steps, wanted[name])
        files[f"{name}.npy"], files[f"next_{name}.npy"] = now, nxt
    for name, spec in single.items():
        if not spec.required:  # the action's, above
            x = _array(arrays[name], name, episode, wanted[name])
            if len(x) not in (steps, steps + 1):
                raise _length(name, len(x), episode, steps, "T or T+1")
            files[f"{name}.npy"] = _floats(x[:steps], name, episode)
    if layout.image_size is not None:
        source = files["rgb.npy"].shape[1:3]
        for key in ("rgb.npy", "next_rgb.npy"):
            files[key] = np.stack([resize_image(im, layout.image_size) for im in files[key]])
        if flow == "given":
            given = _array(arrays["flow"], "flow", episode, None)
            if len(given) != steps or given.shape[1:] != (*source, 2):
                raise EpisodeError(f"episode {episode}: flow has shape {given.shape}, the images' wants "
                                   f"({steps}, {source[0]}, {source[1]}, 2)", "flow")
            given = _floats(given, "flow", episode, np.float32)
            files["flow.npy"] = np.stack([resize_flow(f, layout.image_size) for f in given]).astype(np.float16)
        elif flow == "farneback":
            from vtp.sim.flow import farneback_flow

            files["flow.npy"] = np.stack([farneback_flow(a, b) for a, b in zip(files["rgb.npy"], files["next_rgb.npy"])
                                          ]).astype(np.float16)
    return files


def sample_at(files: Mapping[str, np.ndarray], t: int) -> dict:
    """Step ``t``'s files of an episode's (``episode_files``' and its meta.json lines)."""
    import json

    return {k: (json.loads(str(v[t])) if k == "meta.json" else np.ascontiguousarray(v[t])) for k, v in files.items()}


def _array(x, name: str, episode: int, step_shape: tuple[int, ...] | None) -> np.ndarray:
    x = np.asarray(x)
    spec = _image_spec(name)
    image = spec is not None
    ok = (x.ndim == 4 and x.shape[-1] == spec.image_channels) if image else x.shape[1:] == step_shape
    if x.ndim == 0 or not ok:
        want = f"(steps, H, W, {spec.image_channels})" if image else f"(steps, {step_shape[0]})"
        raise EpisodeError(f"episode {episode}: {name} has shape {x.shape}, the layout wants {want}", name)
    if image and spec.dtype == "uint8" and x.dtype != np.uint8:
        raise EpisodeError(f"episode {episode}: {name} is {x.dtype}; camera images are uint8 RGB, 0-255", name)
    if not image and x.dtype.kind not in "fiu":
        raise EpisodeError(f"episode {episode}: {name} is {x.dtype}, not numbers", name)
    return x


def _floats(x: np.ndarray, name: str, episode: int, dtype=np.float32) -> np.ndarray:
    """``x`` as ``dtype``, refused where a value is not finite or beyond ±VALUE_LIMIT (naming the step)."""
    if x.dtype == np.float16:  # its largest finite value is within the limit
        bad = ~np.isfinite(x)
    else:
        bad = ~np.isfinite(x) | (np.abs(x) > VALUE_LIMIT) if x.dtype.kind == "f" else np.abs(x) > VALUE_LIMIT
    if bad.any():
        at = np.argwhere(bad)[0]
        value = x[tuple(at)]
        what = f"{value} (not finite)" if not np.isfinite(value) else f"{value:g}, beyond ±{VALUE_LIMIT:g} (SI units?)"
        raise EpisodeError(f"episode {episode}, step {int(at[0])}: {name} holds {what}", name)
    return np.ascontiguousarray(x, dtype=dtype)


def _length(name: str, n: int, episode: int, steps: int, wanted: str) -> EpisodeError:
    return EpisodeError(f"episode {episode}: {name} has {n} steps and action {steps} transitions: {name} needs "
                        f"{wanted} rows", name)


def _pair(arrays: Mapping, name: str, episode: int, steps: int, shape) -> tuple[np.ndarray, np.ndarray]:
    """(state at t, state at t+1) of T rows each, from T+1 states or from T states and their next_ array; a
    bad value is named by its row in the array given."""
    x = _array(arrays[name], name, episode, shape)
    nxt = None
    if f"next_{name}" in arrays:
        nxt = _array(arrays[f"next_{name}"], f"next_{name}", episode, shape)
        if len(x) != steps:
            raise _length(name, len(x), episode, steps, f"T = {steps} (with next_{name})")
        if nxt.shape != x.shape:
            raise EpisodeError(f"episode {episode}: next_{name} has shape {nxt.shape}, {name} {x.shape}: they "
                               "need the same", f"next_{name}")
    elif len(x) != steps + 1:
        raise _length(name, len(x), episode, steps, f"T+1 = {steps + 1} (or T with next_{name})")
    if _image_spec(name) is None or _image_spec(name).dtype != "uint8":
        x = _floats(x, name, episode)
        nxt = None if nxt is None else _floats(nxt, f"next_{name}", episode)
    return (x[:-1], x[1:]) if nxt is None else (x, nxt)


def _image_spec(name: str) -> ModalitySpec | None:
    """The spec of the image modality whose array (or ``next_`` array) is ``name``; None: not an image's."""
    stem = name.removeprefix("next_")
    return next((s for s in SPECS.values() if s.image and stem in {_stem(f) for f in (s.file, s.next_file) if f}),
                None)


def _square(image: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    return image[top : top + side, left : left + side]


def resize_image(image: np.ndarray, size: int) -> np.ndarray:
    """An image [H, W, C] centre-cropped to a square and resized to ``size`` (area averaging when smaller,
    bilinear when larger); as it is where it is that size already."""
    import cv2

    square = _square(image)
    if square.shape[0] == size:
        return np.ascontiguousarray(square)
    method = cv2.INTER_AREA if square.shape[0] > size else cv2.INTER_LINEAR
    return np.ascontiguousarray(cv2.resize(square, (size, size), interpolation=method))


def resize_flow(flow: np.ndarray, size: int) -> np.ndarray:
    """A flow [H, W, 2] (pixels) cropped and resized as its images are, its vectors scaled with them."""
    square = _square(flow)
    scale = size / square.shape[0]
    return resize_image(square, size) * np.float32(scale) if scale != 1 else np.ascontiguousarray(square)
