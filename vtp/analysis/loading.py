"""Load a trained checkpoint with its data, and run it over a split: shared by every analysis tool."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vtp.checkpointing import CheckpointError, read_checkpoint
from vtp.data.datamodule import ShardDataModule, keys_for
from vtp.data.normalization import STAT_SHAPES, Normalization
from vtp.model.module import PerceptionModule


def load_model(ckpt_path: str | Path) -> PerceptionModule:
    """The model of a `vtp fit` checkpoint, in eval mode, read without unpickling anything but data."""
    checkpoint = read_checkpoint(ckpt_path)
    # LightningCLI adds its own "_class_path"/"_instantiator" entries; checkpoints from before residual
    # decoding existed decoded s_t+1 directly
    hparams = {k: v for k, v in checkpoint["hyper_parameters"].items() if not k.startswith("_")}
    hparams.setdefault("residual", False)
    try:
        model = PerceptionModule(**hparams)
        model.load_state_dict(checkpoint["state_dict"])
    except (TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"checkpoint {ckpt_path} does not match this vtp's model: {err}") from None
    return model.eval()


def load_datamodule(ckpt_path: str | Path, data: str | Path | None = None, batch_size: int = 256,
                    num_workers: int = 0, extra_keys: tuple[str, ...] = ()) -> ShardDataModule:
    """The data module the checkpoint was trained with (or the folder ``data``), decoding what the model needs."""
    checkpoint = read_checkpoint(ckpt_path)
    saved, hp = checkpoint.get("datamodule_hyper_parameters", {}), checkpoint["hyper_parameters"]
    root = data or saved.get("root")
    if root is None:
        raise ValueError(f"{ckpt_path} does not say which data it was trained on: pass --data DIR")
    keys = sorted(set(keys_for(hp["inputs"], hp["outputs"])) | set(extra_keys) | {"force", "next_force"})
    dm = ShardDataModule(root=str(root), batch_size=batch_size, num_workers=num_workers, keys=keys)
    # standardise with the statistics the model was trained with, whatever the data folder says now
    state = checkpoint["state_dict"]
    dm.normalization = Normalization(
        {m: state[f"norm_mean_{m}"] for m in STAT_SHAPES}, {m: state[f"norm_std_{m}"] for m in STAT_SHAPES}
    )
    return dm


@dataclass
class SplitOutputs:
    """A model run over (part of) a split: latents, predictions (physical units) and the matching truth."""

    encoded: np.ndarray  # [N, latent]
    conditioned: np.ndarray  # [N, latent]
    predictions: dict[str, np.ndarray]  # modality -> [N, ...], physical units
    force: np.ndarray  # [N, 20] force at t, N
    next_force: np.ndarray  # [N, 20] force at t+1, N
    episode: np.ndarray
    step: np.ndarray


@torch.no_grad()
def run_split(model: PerceptionModule, dm: ShardDataModule, split: str = "test", max_samples: int | None = None) -> SplitOutputs:
    norm = model.normalization()
    parts: dict[str, list] = {}
    seen = 0
    for batch in dm.split_loader(split, num_workers=dm.num_workers):
        out = model.predict_step(batch, 0)
        rows = {
            "encoded": out["encoded"], "conditioned": out["conditioned"],
            "force": norm.denormalize("force", batch["force"]), "next_force": norm.denormalize("force", batch["next_force"]),
            "episode": batch["episode"], "step": batch["step"],
            **{f"pred_{m}": out[m] for m in model.hparams.outputs},
        }
        for k, v in rows.items():
            parts.setdefault(k, []).append(v.cpu().numpy())
        seen += len(batch["action"])
        if max_samples is not None and seen >= max_samples:
            break
    cat = {k: np.concatenate(v)[:max_samples] for k, v in parts.items()}
    return SplitOutputs(
        encoded=cat["encoded"], conditioned=cat["conditioned"],
        predictions={m: cat[f"pred_{m}"] for m in model.hparams.outputs},
        force=cat["force"], next_force=cat["next_force"], episode=cat["episode"], step=cat["step"],
    )
