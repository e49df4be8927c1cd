"""The perception model: building blocks, the CVAE (plain nn.Module) and its LightningModule."""

from vtp.model.cvae import CVAEOutput, PerceptionCVAE
from vtp.model.module import PerceptionModule

__all__ = ["CVAEOutput", "PerceptionCVAE", "PerceptionModule"]
