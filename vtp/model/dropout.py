"""Modality dropout: which inputs a sample may lack, in training (at random) and in evaluation (by choice).

A dropped input's encoder code is replaced by a learned one (PerceptionCVAE.absent_codes), as a sensor
that drops out (an occluded camera, a lost encoder) leaves the model to predict from the others.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import TypeVar

FOLLOWS = {"velocity": "proprio"}  # input -> the sensor it derives from, without which it is absent too
T = TypeVar("T")


def follow_sensors(absent: Mapping[str, T], inputs: Collection[str]) -> dict[str, T]:
    """``absent`` with each input of ``inputs`` that derives from an absent sensor (FOLLOWS) absent wherever it is.

    Args:
        absent: input -> where it is absent: a flag, or a boolean mask over a batch's samples.
        inputs: the inputs that may follow their sensor.

    Returns:
        A new mapping: ``absent``, a follower's entry or-ed with its sensor's (or its sensor's, where it had none).
    """
    out = dict(absent)
    for m, sensor in FOLLOWS.items():
        if sensor in out and m in inputs:
            out[m] = out[m] | out[sensor] if m in out else out[sensor]
    return out


def with_followers(names: list[str], inputs: list[str]) -> list[str]:
    """The inputs absent when ``names`` are (``absent_inputs``), in the order of ``inputs``, with their followers.

    Raises:
        ValueError: a name that is not an input.
    """
    if unknown := sorted(set(names) - set(inputs)):
        raise ValueError(f"absent_inputs {unknown} are not inputs; inputs: {list(inputs)}")
    absent = follow_sensors(dict.fromkeys(names, True), inputs)
    return [m for m in inputs if m in absent]


def modality_dropouts(probabilities: dict[str, float], inputs: list[str]) -> dict[str, float]:
    """{input: p} checked, with velocity droppable (at its own p, 0 by default) wherever proprio is."""
    if unknown := sorted(set(probabilities) - set(inputs)):
        raise ValueError(f"modality_dropout for {unknown}, which are not inputs; inputs: {list(inputs)}")
    for m, p in probabilities.items():
        if not 0 <= p < 1:
            raise ValueError(f"modality_dropout[{m!r}] must be in [0, 1), got {p}")
    out = {m: float(probabilities[m]) for m in inputs if m in probabilities}
    for m, sensor in FOLLOWS.items():
        if sensor in out and m in inputs:
            out.setdefault(m, 0.0)
    return out
