"""The optional heads beside the ELBO, and their loss weights: one place, as ``cvae.Defaults`` is for the network.

A weight of 0 means no head. PerceptionModule takes the weights as flat arguments (LightningCLI's
``--model.init_args.contact_weight``); ``Heads.from_hparams`` reads them back from a checkpoint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields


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

    def check(self, outputs: Sequence[str]) -> Heads:
        """Self, or ValueError naming the weight that is negative or asks for a force head without force out."""
        for f in fields(self):
            if getattr(self, f.name) < 0:
                raise ValueError(f"{f.name} must be >= 0, got {getattr(self, f.name)}")
        for name in ("contact_weight", "variance_weight"):
            if getattr(self, name) > 0 and "force" not in outputs:
                raise ValueError(f"{name} must be >= 0, and > 0 only with force among the outputs; got "
                                 f"{getattr(self, name)} with outputs {list(outputs)}")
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
