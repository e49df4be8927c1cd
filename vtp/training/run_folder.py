"""The folders a `vtp fit` writes: its run folder (the logger's ``version_N``) and its checkpoint folder.

- One writer each: a fit holds both folders' vtp.core.files.FolderLock for as long as it runs, so a second fit
  on the same run, or sharing its ``--checkpoint.dirpath``, is refused before it writes anything.
- A new fit never writes into what an earlier run left: a run folder that holds anything, or a checkpoint
  folder that holds checkpoints, is refused in one line, unless the fit resumes from a checkpoint of that
  same folder (then it continues the run there).
- What vtp writes into the run folder is written whole or not at all (vtp.core.files): ``config.yaml``
  (RunConfig) and the TensorBoard logger's ``hparams.yaml`` (AtomicHparams). TensorBoard's event file, a
  log appended to, is not; its full disk is one line too (``quiet_full_disk_in_threads``).
"""

from __future__ import annotations

import contextlib
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path

import lightning.pytorch as pl
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import SaveConfigCallback
from lightning.pytorch.core.saving import save_hparams_to_yaml
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger
from lightning.pytorch.utilities.rank_zero import rank_zero_only

from vtp.core.files import LOCK_FILE, FolderLock, OutputError, atomic_path, full_error, within, write_text

# The checkpoint folder of a fit holds its lock file, and a new fit is refused a folder holding checkpoints:
# Lightning's warning about a folder that is not empty says nothing more
warnings.filterwarnings("ignore", message="Checkpoint directory .* exists and is not empty", category=UserWarning)


class RunConfig(SaveConfigCallback):
    """``config.yaml`` in the run folder, as Lightning's SaveConfigCallback writes it, but written whole: under a
    temporary name, then renamed (a full disk leaves no truncated config.yaml). Whether it may replace one is
    decided before the fit starts (``refuse_earlier_run``)."""

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        if self.already_saved:
            return
        log_dir = trainer.log_dir  # on every rank: it broadcasts rank 0's
        if trainer.is_global_zero and log_dir is not None:
            write_text(Path(log_dir) / self.config_filename, self.parser.dump(self.config, skip_none=False))
        self.already_saved = True


class AtomicHparams(TensorBoardLogger):
    """Lightning's TensorBoardLogger, its ``hparams.yaml`` written whole (temporary name, then renamed). The
    logger a config names is given this class when the trainer is made (``write_hparams_whole``): it holds
    no state of its own, and the run's config.yaml still names the logger the user chose."""

    @rank_zero_only
    def save(self) -> None:
        hparams = Path(self.log_dir) / self.NAME_HPARAMS_FILE
        if "://" not in self.log_dir and hparams.parent.is_dir() and not hparams.is_file():
            with atomic_path(hparams) as tmp:
                save_hparams_to_yaml(tmp, self.hparams)
        super().save()  # which writes hparams.yaml only where there is none yet


def write_hparams_whole(loggers: object) -> None:
    """Each plain TensorBoardLogger of ``loggers`` (one logger, a list, or None) as AtomicHparams."""
    for logger in loggers if isinstance(loggers, list) else [loggers]:
        if type(logger) is TensorBoardLogger:
            logger.__class__ = AtomicHparams


def run_folder(trainer: pl.Trainer) -> Path | None:
    """The folder the run's logger writes, on rank 0: None without a logger, under fast_dev_run, and on the
    other ranks of a multi-device run (which write into rank 0's). Asked before the run starts, while
    ``trainer.log_dir`` has no other rank to wait for."""
    if rank_zero_only.rank != 0 or not trainer.loggers or trainer.fast_dev_run:
        return None
    log_dir = trainer.log_dir
    return Path(log_dir) if log_dir is not None else None


def checkpoint_folders(trainer: pl.Trainer, run: Path | None) -> list[Path]:
    """The folders the fit's checkpoint callbacks write: each one's ``dirpath``, or ``run/checkpoints``, where
    ModelCheckpoint puts them in a TensorBoard or CSV logger's ``run`` when it is not given one (none under
    fast_dev_run, which writes no checkpoint)."""
    if trainer.fast_dev_run:
        return []
    folders = [Path(cb.dirpath) if cb.dirpath else run / "checkpoints" if run else None
               for cb in trainer.checkpoint_callbacks if isinstance(cb, ModelCheckpoint)]
    return list(dict.fromkeys(f for f in folders if f is not None and "://" not in str(f)))  # remote: not ours to lock


def _names(paths: list[Path]) -> str:
    shown = ", ".join(p.name for p in paths[:3])
    return shown + (f" and {len(paths) - 3} more" if len(paths) > 3 else "")


def refuse_earlier_run(run: Path | None, own_run: bool, checkpoints: list[Path], resumed: str | Path | None) -> None:
    """OutputError if this fit would write into what an earlier run left: ``run`` holding anything (where it is
    the run's own folder, ``own_run``: a TensorBoard or CSV logger's version folder), or a checkpoint folder
    holding checkpoints, unless ``resumed`` (the checkpoint the fit resumes from) lies in that folder; a run folder
    is also its fit's own to log on into where ``resumed`` lies in one of the fit's checkpoint folders (a fit whose
    --checkpoint.dirpath is outside its run folder, resumed as the refusal below says)."""
    def resumes(folder: Path) -> bool:
        return resumed is not None and within(resumed, folder)

    continued = any(resumes(folder) for folder in checkpoints)
    if run is not None and own_run and run.is_dir() and not (resumes(run) or continued):
        if held := sorted(p for p in run.iterdir() if not p.name.startswith(LOCK_FILE)):
            last = next((folder / "last.ckpt" for folder in checkpoints if (folder / "last.ckpt").is_file()), None)
            resume = f"resume that run with --ckpt_path {last}, or " if last else ""
            raise OutputError(f"{run} holds an earlier run ({_names(held)}): a new fit does not write into it; "
                              f"{resume}start a new version (another --trainer.logger.init_args.version, or none)")
    for folder in checkpoints:
        held = sorted(folder.glob("*.ckpt")) if folder.is_dir() else []
        if held and not resumes(folder):
            raise OutputError(f"{folder} holds the checkpoints of an earlier fit ({_names(held)}): a new fit does not "
                              f"write over them; resume that fit with --ckpt_path {folder / 'last.ckpt'}, or name "
                              "another --checkpoint.dirpath")


@contextlib.contextmanager
def fit_folders_held(trainer: pl.Trainer, resumed: str | Path | None) -> Iterator[Path | None]:
    """Around a fit: refuse what an earlier run left (``refuse_earlier_run``), then hold the lock of the run
    folder and of each checkpoint folder until the fit ends. Rank 0 does both; the other ranks of a
    multi-device run write into its folders. Yields the run folder (``run_folder``)."""
    if rank_zero_only.rank != 0:
        yield None
        return
    run = run_folder(trainer)
    own_run = isinstance(trainer.logger, (TensorBoardLogger, CSVLogger))  # a version folder; others log elsewhere
    checkpoints = checkpoint_folders(trainer, run if own_run else None)
    folders = list(dict.fromkeys([*([run] if run else []), *checkpoints]))
    for folder in folders:  # a folder being written now is busy, whatever it holds
        FolderLock(folder).check_free()
    refuse_earlier_run(run, own_run, checkpoints, resumed)
    with contextlib.ExitStack() as held:
        for folder in folders:
            held.enter_context(FolderLock(folder, tidy=True))  # a fit refused at its start leaves no folder
        yield run


@contextlib.contextmanager
def quiet_full_disk_in_threads() -> Iterator[None]:
    """TensorBoard writes its event file from a thread of its own. On a full disk that thread dies, and Python
    prints its traceback; TensorBoard raises the same error again in the run's thread at its next write or
    flush, where vtp words it in one line. While the block runs, a thread's full-disk error is left to that
    line (any other error of a thread is printed as before)."""
    previous = threading.excepthook

    def hook(args: threading.ExceptHookArgs) -> None:
        if args.exc_value is None or full_error(args.exc_value) is None:
            previous(args)

    threading.excepthook = hook
    try:
        yield
    finally:
        threading.excepthook = previous
