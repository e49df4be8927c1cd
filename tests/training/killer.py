"""A callback that SIGKILLs its own `vtp fit` process: a run dying mid-fit, for the resume tests."""

from __future__ import annotations

import os
import signal

from lightning.pytorch.callbacks import Callback


class KillAfterEpoch(Callback):
    """Kill the process once training epoch ``epoch`` is over and its checkpoints are written: at the start of
    the next one (ModelCheckpoint saves in its own ``on_train_epoch_end``, which runs after this callback's)."""

    def __init__(self, epoch: int):
        self.epoch = epoch

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        if trainer.current_epoch == self.epoch + 1:
            os.kill(os.getpid(), signal.SIGKILL)
