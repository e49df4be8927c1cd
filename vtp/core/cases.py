"""The paper's modality cases and their labels: defined here only (units: vtp.core.modalities).

A case is named by its (inputs, outputs): ``proprio`` (proprioception in, proprioception and force out),
``vision_prop`` (vision and proprioception in) and ``vision_prop_flow`` (vision and proprioception in,
optical flow out too). Force is always an output and never an input. A model also given ``velocity``
(proprio_t - proprio_t-1, vtp.data.velocity) is its case with ``+velocity`` appended.
"""

from __future__ import annotations

from collections.abc import Sequence

CASES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {  # name -> (inputs, outputs), the paper's order
    "proprio": (("proprio",), ("proprio", "force")),
    "vision_prop": (("vision", "proprio"), ("proprio", "force")),
    "vision_prop_flow": (("vision", "proprio"), ("proprio", "force", "flow")),
}
CASE_LABELS = {"proprio": "only proprioception", "vision_prop": "with vision as input",
               "vision_prop_flow": "with vision as input and output"}  # Table 1's and Fig. 8A's row labels

_BY_MODALITIES = {(frozenset(i), frozenset(o)): name for name, (i, o) in CASES.items()}


VELOCITY = "velocity"


def case_name(inputs: Sequence[str], outputs: Sequence[str]) -> str:
    """`proprio`, `vision_prop`, `vision_prop_flow` for the paper's cases (`proprio+velocity`, ... given
    velocity too), else `in1+in2->out1+out2`."""
    rest = [m for m in inputs if m != VELOCITY]
    name = _BY_MODALITIES.get((frozenset(rest), frozenset(outputs)))
    if name is None:
        return f"{'+'.join(inputs)}->{'+'.join(outputs)}"
    return name + ("+velocity" if VELOCITY in inputs else "")


def modality_label(inputs: Sequence[str], outputs: Sequence[str]) -> str:
    """The row label of Table 1 for a model's modalities (the nearest paper case's label)."""
    rest, outputs = [m for m in inputs if m != VELOCITY], list(outputs)
    suffix = ", and velocity" if VELOCITY in inputs else ""
    if rest == ["proprio"]:
        return CASE_LABELS["proprio"] + suffix
    if "vision" in rest and "flow" in outputs:
        return CASE_LABELS["vision_prop_flow"] + suffix
    if "vision" in rest:
        return CASE_LABELS["vision_prop"] + suffix
    return "inputs: " + ", ".join(inputs)
