"""Modality dropout: which inputs a sample may lack, in training (at random) and in evaluation (by choice).

A dropped input's encoder code is replaced by a learned one (PerceptionCVAE.absent_codes), as a sensor
that drops out (an occluded camera, a lost encoder) leaves the model to predict from the others.
"""

from __future__ import annotations

FOLLOWS = {"velocity": "proprio"}  # input -> the sensor it derives from, without which it is absent too


def with_followers(names: list[str], inputs: list[str]) -> list[str]:
    if unknown := sorted(set(names) - set(inputs)):
        raise ValueError(f"absent_inputs {unknown} are not inputs; inputs: {list(inputs)}")
    return [m for m in inputs if m in names or (FOLLOWS.get(m) in names)]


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
