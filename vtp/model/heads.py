"""The optional heads beside the ELBO, and their loss weights, in one place.

A weight of 0 means no head. ``Heads`` is part of the network's config (vtp.model.cvae.CVAEConfig: which heads the
network has follows from their weights), so LightningCLI takes them as
``--model.init_args.network.heads.contact_weight``. Each head learns a target that a robot's data may lack:
``unserved`` says why one cannot be trained there.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Literal

from vtp.core.layout import Layout

HEADS_KEY = "model.init_args.network.heads"  # where LightningCLI takes the heads' weights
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
    """Loss weights of the heads (0: no head). ``contact_weight`` and ``distance_weight`` may be ``auto`` until the
    training module settles them on its data (vtp.model.module.settle_auto); a network is built of numbers only.

    Attributes:
        contact_weight: weight of the contact head's loss, the binary cross-entropy of each link's contact at t+1
            (force above the contact threshold, vtp.data.stats); 0: no head. With the head, the contact metrics
            (onset AUROC, ...) score its probabilities, not the predicted force. auto: 1 where the data hold force
            and force is an output, 0 elsewhere.
        distance_weight: weight of the distance head's loss, the MSE of each link's distance to the nearest box at
            t (object_distance.npy, over its 0.1 m clip) decoded from the encoded latent; 0: no head. auto: where
            the data hold object_distance.npy, 30 with vision among the inputs and 10 without
            (vtp.model.module.recipe_value); 0 elsewhere. A training target only, never an input: it asks the
            encoded state to hold where the boxes are. Validation and test log its RMSE in m
            ({stage}/rmse_object_distance).
        variance_weight: weight of the variance head's loss, the Gaussian negative log-likelihood of each link's
            next-force error (the force prediction's, held fixed) under the head's variance; 0: no head. The head
            reads the conditioned latent detached, so the model and its force predictions are what they would be
            without it: it only learns how far off they are, state by state and action by action (the aleatoric
            variance of PETS, Chua et al. 2018), for a planner that scores the expected cost.
        next_distance_weight: weight of the next-distance head's loss, the MSE of each link's distance to the
            nearest box at t+1 (the episode's next object_distance.npy; needs ``in_memory`` data) decoded from the
            conditioned latent; 0: no head. A planner scores it ahead of a contact (vtp.control, the avoid task's
            proximity term). Validation and test log its RMSE in m ({stage}/rmse_next_object_distance).
    """

    contact_weight: float | Literal["auto"] = 0.0
    distance_weight: float | Literal["auto"] = 0.0
    variance_weight: float = 0.0
    next_distance_weight: float = 0.0

    @classmethod
    def of(cls, heads: Heads | Mapping) -> Heads:
        """``heads`` itself, or the Heads of a mapping of weights (a checkpoint's).

        Args:
            heads: a Heads, or weights by name (missing ones are 0; auto is kept).

        Returns:
            The weights.

        Raises:
            TypeError: a weight that is not one of Heads'.
        """
        if isinstance(heads, Heads):
            return heads
        if unknown := sorted(set(heads) - {f.name for f in fields(cls)}):
            raise TypeError(f"unknown head weights {unknown}; known: {[f.name for f in fields(cls)]}")
        return cls(**{k: v if v == "auto" else float(v or 0.0) for k, v in heads.items()})

    def check(self, outputs: Sequence[str], layout: Layout | None = None, where: str = "this dataset") -> Heads:
        """The weights, checked for a model of these outputs on the data of a robot.

        Args:
            outputs: the model's output modalities.
            layout: the robot's; None: not known (only the outputs are asked about).
            where: the data, as a message names them (their folder).

        Returns:
            Self.

        Raises:
            ValueError: a weight still auto, a negative one, or one that asks for a head that a model of these
                outputs cannot have (a force head without force out) or whose target the data do not hold; with the
                fix.
        """
        where = where if layout is None else f"{where} ({layout.describe()})"
        for f in fields(self):
            weight = getattr(self, f.name)
            if weight == "auto":
                raise ValueError(f"{f.name} auto is settled on the data the model trains on: build the network "
                                 "through PerceptionModule, or give a number")
            if weight < 0:
                raise ValueError(f"{f.name} must be >= 0, got {weight}")
            if weight > 0 and (reason := unserved(f.name, layout, outputs, where)):
                auto = " (or auto: the head where the data allow it)" if f.name in AUTO_HEADS else ""
                raise ValueError(f"{f.name} {weight} asks for the {HEAD_NAMES[f.name]} head, and {reason}: set "
                                 f"--{HEADS_KEY}.{f.name} 0{auto}")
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
