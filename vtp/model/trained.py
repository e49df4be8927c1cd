"""A trained network as inference needs it: the CVAE and the dataset statistics, without the training module.

``build_cvae`` turns a model's hyperparameters (PerceptionModule's arguments, as a checkpoint stores them: the
network's config, vtp.model.cvae.CVAEConfig, under ``network``, the robot's layout under ``layout``) into its
PerceptionCVAE; the training module builds its network through it too, so the two cannot disagree.
``TrainedCVAE`` is that network with its statistics, whose state-dict keys (``model.*``, ``stats.*``)
are a checkpoint's own: vtp.inference.loading.load_cvae reads one into it.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from lightning.pytorch.utilities.parsing import AttributeDict
from torch import Tensor, nn

from vtp.core.layout import Layout
from vtp.core.modalities import HEAD_OUTPUTS, MODALITIES
from vtp.data.normalization import Statistics
from vtp.model.cvae import CVAEConfig, CVAEOutput, PerceptionCVAE
from vtp.model.dropout import modality_dropouts


def layout_of_hparams(hparams: Mapping) -> Layout:
    """The robot a model was built for: its ``layout`` hyperparameter (a Layout, or Layout.to_json).

    Raises:
        ValueError: no layout (a model needs the robot it is sized for), or one that does not read.
    """
    layout = hparams.get("layout")
    if layout is None:
        raise ValueError("the model's hyperparameters hold no layout: give PerceptionModule the robot's "
                         "(layout=datamodule.layout.to_json(), or data=DataSource.of(datamodule))")
    return layout if isinstance(layout, Layout) else Layout.from_json(layout, "the model's layout")


def build_cvae(hparams: Mapping) -> PerceptionCVAE:
    """The PerceptionCVAE of a model with these hyperparameters: its ``network`` (a CVAEConfig, or the mapping a
    checkpoint holds), its ``layout`` and the inputs its ``modality_dropout`` may drop."""
    network = CVAEConfig.of(hparams.get("network") or {})
    droppable = modality_dropouts(hparams.get("modality_dropout") or {}, list(network.inputs))
    return PerceptionCVAE(network, layout_of_hparams(hparams), droppable=tuple(droppable))


def heads_of(cvae: PerceptionCVAE) -> list[str]:
    """The heads a network has, by their names in vtp.core.modalities.HEAD_OUTPUTS."""
    present = {"contact": cvae.contact_head, "variance": cvae.variance_head, "next_distance": cvae.next_distance_head}
    return [name for name in HEAD_OUTPUTS if present[name] is not None]


def physical_outputs(out: CVAEOutput, norm: Statistics) -> dict[str, Tensor]:
    """A forward pass's predictions in physical units, named as vtp.core.modalities names them (images
    channels-last, as the shards store them), then the encoded (mean) and conditioned latents."""
    results = {}
    for m, p in out.predictions.items():
        value = norm.destandardize(m, p)
        if value.dim() == 4:  # an image [B, C, H, W] -> channels-last
            value = value.permute(0, 2, 3, 1)
        results[MODALITIES[m].output_name] = value
    if out.contact is not None:
        results[HEAD_OUTPUTS["contact"].name] = torch.sigmoid(out.contact)
    if out.force_logvar is not None:  # the variance head's standard deviation of the force error, in N
        results[HEAD_OUTPUTS["variance"].name] = norm.std_from_logvar("force", out.force_logvar)
    if out.next_distance is not None:  # in m
        results[HEAD_OUTPUTS["next_distance"].name] = norm.distance_m(out.next_distance)
    return {**results, "encoded": out.mu, "conditioned": out.c}


class TrainedCVAE(nn.Module):
    """A checkpoint's network and statistics: ``model`` (the PerceptionCVAE), ``normalization()`` and
    ``hparams`` and ``layout``, as the training module offers them, for the Predictor, the export and control's
    rollouts."""

    def __init__(self, hparams: Mapping):
        super().__init__()
        self.hparams = AttributeDict(hparams)
        self.model = build_cvae(hparams)
        self.layout = self.model.layout
        self.stats = Statistics(self.layout)

    def normalization(self) -> Statistics:
        """The statistics it standardises and restores with (its state dict's ``stats``)."""
        return self.stats

    @property
    def device(self):
        return next(self.parameters()).device
