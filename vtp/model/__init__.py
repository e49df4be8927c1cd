"""The perception model: building blocks, the CVAE (plain nn.Module), its config and its LightningModule."""

from vtp.model.cvae import CVAEConfig, CVAEOutput, PerceptionCVAE
from vtp.model.heads import Heads
from vtp.model.module import DataSource, PerceptionModule

__all__ = ["CVAEConfig", "CVAEOutput", "DataSource", "Heads", "PerceptionCVAE", "PerceptionModule"]
