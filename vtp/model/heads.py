"""The optional heads beside the ELBO, and their loss weights: one place, as ``cvae.Defaults`` is for the network.

A weight of 0 means no head. PerceptionModule takes the weights as flat arguments (LightningCLI's
``--model.init_args.contact_weight``); ``Heads.from_hparams`` reads them back from a checkpoint. Each head
learns a target that a robot's data may lack: ``unserved`` says why one cannot be trained there.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

from vtp.core.layout import Layout

AUTO_HEADS = ("contact_weight", "distance_weight")  # the heads whose weight may be PerceptionModule's "auto"
HEAD_NAMES = {"contact_weight": "contact", "distance_weight": "distance", "variance_weight": "variance",
              "next_distance_weight": "next-distance"}


def unserved(name: str, layout: Layout | None, outputs: Sequence[str], where: str = "this dataset") -> str | None:
    """Why a head cannot be trained by a model of these outputs on the data of a robot of ``layout``, as a clause;
    None where it can.

    Args:
        name: the head's weight (contact_weight, distance_weight, variance_weight, next_distance_weight).
        layout: the robot's; None: not known (only the outputs are asked about).
        outputs: the model's output modalities.
        where: the data, as the clause names them (their folder).

    Returns:
        E.g. "data/lift holds no object_distance.npy (...)"; None where the head can be trained.
    """
    if name in ("contact_weight", "variance_weight"):
        if "force" not in outputs:
            return f"it is the force prediction's, and force is not among the outputs {list(outputs)}"
        if layout is not None and layout.force is None:
            return f"{where} holds no force (force.npy), which the {HEAD_NAMES[name]} head learns from"
    elif layout is not None and not layout.partner:
        return (f"{where} holds no object_distance.npy (each force sensor's distance to the nearest object, which "
                "vtp's simulator records)")
    return None


@dataclass(frozen=True)
class Heads:
    """Loss weights of the heads (0: no head).

    Attributes:
        contact_weight: the contact head's binary cross-entropy of each link's contact at t+1.
        distance_weight: the distance head's MSE of each link's distance to the nearest box at t (encoded latent).
        variance_weight: the variance head's Gaussian NLL of each link's next-force error (conditioned latent,
            detached: the model is unchanged by it).
        next_distance_weight: the next-distance head's MSE of each link's distance to the nearest box at t+1.
    """

    contact_weight: float = 0.0
    distance_weight: float = 0.0
    variance_weight: float = 0.0
    next_distance_weight: float = 0.0

    @classmethod
    def from_hparams(cls, hparams: Mapping) -> Heads:
        return cls(**{f.name: float(hparams.get(f.name, 0.0) or 0.0) for f in fields(cls)})

    def check(self, outputs: Sequence[str], layout: Layout | None = None, where: str = "this dataset") -> Heads:
        """Self, or ValueError naming the weight that is negative, or asks for a head that a model of these
        outputs cannot have (a force head without force out) or, given the robot's ``layout``, one whose target
        the data (``where``) do not hold; with the fix."""
        where = where if layout is None else f"{where} ({layout.describe()})"
        for f in fields(self):
            weight = getattr(self, f.name)
            if weight < 0:
                raise ValueError(f"{f.name} must be >= 0, got {weight}")
            if weight > 0 and (reason := unserved(f.name, layout, outputs, where)):
                auto = " (or auto: the head where the data allow it)" if f.name in AUTO_HEADS else ""
                raise ValueError(f"{f.name} {weight} asks for the {HEAD_NAMES[f.name]} head, and {reason}: set "
                                 f"--model.init_args.{f.name} 0{auto}")
        return self

    @property
    def any(self) -> bool:
        """Whether the model has a head (each reads the force sensors' channels)."""
        return any(getattr(self, f.name) > 0 for f in fields(self))

    @property
    def cvae_flags(self) -> dict[str, bool]:
        """PerceptionCVAE's head switches."""
        return {"contact_head": self.contact_weight > 0, "distance_head": self.distance_weight > 0,
                "variance_head": self.variance_weight > 0, "next_distance_head": self.next_distance_weight > 0}

    @property
    def extra_batch_keys(self) -> list[str]:
        """Batch keys beyond the inputs' and outputs' that the heads' losses read: the distance heads' targets."""
        return [key for key, weight in (("object_distance", self.distance_weight),
                                        ("next_object_distance", self.next_distance_weight)) if weight > 0]
