"""Multi-step metrics of `vtp test`: open-loop rollouts of k steps over the test split, at the test epoch's end.

The rollout is Fig. 5E's (vtp.analysis.rollouts.rollout_predictions): the model fed its own predictions
(proprioception as predicted, velocity as the predicted change of proprioception, vision held or warped by a
predicted flow), the true actions given. The network runs as the test step runs it: the mean latent, without
the ``absent_inputs``, its predictions kept in the layout's ranges (vtp.model.cvae.in_range) before they are
scored and fed back, and a contact head's probability as the contact score where it has one; so the figures
at k = 1 are the one-step ones. What is scored, and the names (``test/rollout8_rmse_force``, ...), are
vtp.evaluation.rollout_metrics's.

The test split is read whole, in stored order, by the first process (DDP's rank 0) alone, which logs the
figures; the others' test metrics are all-reduced, and rank 0 writes test_metrics.json.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import SimpleNamespace
from typing import Literal

import lightning.pytorch as L
import numpy as np
import torch
from lightning.pytorch.callbacks import Callback
from torch import Tensor, nn

from vtp.core.config import ConfigError
from vtp.core.modalities import MODALITIES, TARGET_KEYS
from vtp.evaluation.rollout_metrics import DEFAULT_STEPS, check_steps, no_windows, score_step, windows
from vtp.model.cvae import in_range

CONTACT_LOGIT = "contact_logit"  # the contact head's logits, carried through the rollout beside the outputs
WINDOW_BLOCK = 1024  # windows rolled out together: bounds the memory of k steps of images and flow


class TestNetwork(nn.Module):
    """The CVAE as the test step runs it, in the form ``rollout_predictions`` takes (``inputs``, ``outputs``, and
    ``forward(batch, sample=False).predictions``): without the absent inputs, its predictions in the layout's
    ranges, and the contact head's logits as one more output (``CONTACT_LOGIT``). An output predicted as the change
    of an absent input (proprio, where proprio is absent) is not predicted, as in the test step, and so not among
    ``outputs``. Batches come and go on the CPU; the network runs on the module's device.

    Args:
        module: the trained PerceptionModule.
    """

    def __init__(self, module: L.LightningModule):
        super().__init__()
        self.module = module
        absent = set(getattr(module, "absent", ()) or ())
        cvae = module.model
        self.inputs = [m for m in cvae.inputs if m not in absent]
        # PerceptionCVAE.decode leaves out an output that is the change of an absent input
        self.predicted = [m for m in cvae.outputs if not (m in cvae.residual and m in absent)]
        self.outputs = [*self.predicted, *([CONTACT_LOGIT] if cvae.contact_head is not None else [])]

    def forward(self, batch: Mapping[str, Tensor], sample: bool = False) -> SimpleNamespace:
        """One step on a standardised CPU batch: ``predictions`` by output (and ``CONTACT_LOGIT``), on the CPU.

        Args:
            batch: the state at t (the present inputs) and the action, standardised.
            sample: ignored: the test step uses the mean latent.
        """
        device = self.module.device
        out = self.module.model({k: v.to(device) for k, v in batch.items()}, sample=False)
        out = in_range(out, self.module.normalization(), self.module.layout)
        predictions = {m: v.float().cpu() for m, v in out.predictions.items()}
        if out.contact is not None:
            predictions[CONTACT_LOGIT] = out.contact.float().cpu()
        return SimpleNamespace(predictions=predictions)


class RolloutMetrics(Callback):
    """Open-loop rollouts of ``steps`` steps over the test split at the test epoch's end, logged as
    ``test/rollout{k}_*`` (and so in test_metrics.json): the k-th step's force RMSE (N), proprioception's RMSE
    per unit group, other outputs' RMSE and the contact-onset AUROC, over every window of k consecutive steps
    of the split's episodes. A k longer than every episode has no figures, and a line says so.

    Args:
        enabled: run the rollouts after `vtp test` and `vtp fit --test_after_fit true`; false: leave them out.
        steps: the rollout lengths k, each >= 1.
        vision_feedback: a vision model without a flow output: hold the first frame (``hold``) or give the true
            frames (``true``); a model with a flow output warps the frame by its predicted flow.
        chunk: samples per forward pass.

    Raises:
        ConfigError: a step below 1, or a chunk below 1.
    """

    def __init__(self, enabled: bool = True, steps: list[int] = list(DEFAULT_STEPS),  # noqa: B006, B008
                 vision_feedback: Literal["hold", "true"] = "hold", chunk: int = 256):
        try:
            self.steps = check_steps(steps, "--rollouts.steps")
        except ValueError as err:
            raise ConfigError(str(err), "rollouts.steps") from None
        if chunk < 1:
            raise ConfigError(f"--rollouts.chunk must be >= 1, got {chunk}", "rollouts.chunk")
        self.enabled, self.vision_feedback, self.chunk = enabled, vision_feedback, chunk
        self.metrics: dict[str, float] = {}  # the last test pass's figures, without the stage prefix

    def on_test_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """Roll the model out over the test split (the first process only) and log the figures."""
        self.metrics = {}
        if not self.enabled or not self.steps or not trainer.is_global_zero:
            return
        dm = trainer.datamodule
        if not hasattr(dm, "split_loader"):
            print(f"vtp test: no open-loop rollouts: the data module {type(dm).__name__} reads no split in order")
            return
        self.metrics = rollout_metrics(pl_module, dm, self.steps, self.vision_feedback, self.chunk)
        pl_module.log_dict({f"test/{k}": v for k, v in self.metrics.items()}, rank_zero_only=True)


@torch.no_grad()
def rollout_metrics(module: L.LightningModule, dm, steps: tuple[int, ...] = DEFAULT_STEPS,
                    vision_feedback: str = "hold", chunk: int = 256, say=print,
                    block: int = WINDOW_BLOCK) -> dict[str, float]:
    """The k-step figures of ``module`` on ``dm``'s test split (vtp.evaluation.rollout_metrics's names, no stage
    prefix); ``say`` gets the one line naming the k that no episode is long enough for.

    Args:
        module: the trained PerceptionModule, in eval mode.
        dm: its data module (a ShardDataModule: ``split_loader``).
        steps: the rollout lengths.
        vision_feedback: see RolloutMetrics.
        chunk: samples per forward pass.
        say: where the line about missing k goes.
        block: windows rolled out together (the figures do not depend on it).
    """
    # imported here: the analysis modules load scikit-learn and matplotlib, which a fit that tests nothing need not
    from vtp.analysis.loading import model_normalization
    from vtp.analysis.rollouts import rollout_predictions
    from vtp.analysis.split_data import load_split

    norm = model_normalization(module)
    data = load_split(dm, "test", normalization=norm)
    network = TestNetwork(module)
    view = SimpleNamespace(model=network, normalization=lambda: norm)  # what rollout_predictions reads of a module
    outputs, b, out, missing = network.predicted, data.batch, {}, []
    # score_step's own figures: the contact sensor's (force: RMSE and onsets) and the robot's state's (proprio: by
    # unit group); every other output by its RMSE alone
    force = next((m for m in outputs if MODALITIES[m].contact), None)
    proprio = next((m for m in outputs if MODALITIES[m].required), None)

    def physical(m: str, x: Tensor) -> np.ndarray:
        return norm.destandardize(m, x).double().numpy()

    for k in steps:
        w = windows(data.episode, data.step, k)
        if len(w) == 0:
            missing.append(k)
            continue
        last = torch.as_tensor(w[:, -1])
        # windows a block at a time: a rollout keeps every step's predictions, of every window it is given
        parts = [rollout_predictions(view, data, w[i:i + block], vision_feedback, chunk)["rollout"]
                 for i in range(0, len(w), block)]
        pred = {m: torch.cat([part[m][-1] for part in parts]) for m in parts[0]}

        true = {m: physical(m, b[TARGET_KEYS[m]][last]) for m in outputs}
        score, contact = None, None
        if CONTACT_LOGIT in pred:  # the head's probabilities, as the one-step contact metrics take them
            probability = torch.sigmoid(pred[CONTACT_LOGIT])
            score, contact = probability.amax(-1).numpy(), (probability > 0.5).any(-1).numpy()
        out.update(score_step(
            k, module.layout, len(w), force=physical(force, b[force][last]) if force else None,
            next_force=true.get(force), pred_next_force=physical(force, pred[force]) if force else None,
            next_proprio=true.get(proprio), pred_next_proprio=physical(proprio, pred[proprio]) if proprio else None,
            contact_score=score if force else None, contact=contact if force else None,
            others={m: (physical(m, pred[m]), true[m]) for m in outputs if m not in (force, proprio)}))
    if missing:
        say(f"vtp test: {no_windows(missing, data.episode, data.step, 'the test split')}")
    return out
