"""`vtp fit | validate | test | predict`: one LightningCLI, used by the console script and the tests."""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import warnings
from pathlib import Path

from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI
from lightning.pytorch.plugins.io import CheckpointIO
from lightning.pytorch.trainer import Trainer
from lightning.pytorch.utilities import rank_zero_only

from vtp.core.config import ConfigError
from vtp.core.filenames import DATASET_MANIFEST, TEST_METRICS
from vtp.core.files import one_line_os_error, write_text
from vtp.core.layout import Layout
from vtp.core.modalities import unit_groups, unit_text
from vtp.data.datamodule import ShardDataModule
from vtp.model.checkpoint import CheckpointError, current_hparams, read_checkpoint
from vtp.model.metrics import unit_rmse_name
from vtp.model.module import AUTO_KEYS, AUTO_SETTINGS, DataSource, PerceptionModule
from vtp.training.checkpoints import (
    NAMED,
    AtomicCheckpointIO,
    LastCheckpoint,
    StepSeed,
    checkpoint_folder,
    named_checkpoint,
    run_version_of,
)
from vtp.training.figures import PredictionFigures
from vtp.training.multistep import RolloutMetrics
from vtp.training.prediction_writer import PredictionWriter
from vtp.training.run_folder import (
    RunConfig,
    fit_folders_held,
    quiet_full_disk_in_threads,
    run_folder,
    write_hparams_whole,
)

# Each loader worker of ShardStream reads its own shards, so the length it reports holds (to a batch per worker)
warnings.filterwarnings("ignore", message="Your `IterableDataset` has `__len__` defined", category=UserWarning)
# Ctrl-C: run_lightning's Interrupted says what the run kept, in place of Lightning's "attempting graceful shutdown"
logging.getLogger("lightning.pytorch.utilities.rank_zero").addFilter(
    lambda record: not record.getMessage().lstrip().startswith("Detected KeyboardInterrupt"))

EVALUATION_HPARAMS = ("absent_inputs",)  # model settings a test or predict run chooses, whatever the checkpoint says
TRAINER_DEFAULTS = {
    "logger": {
        "class_path": "lightning.pytorch.loggers.TensorBoardLogger",
        "init_args": {"save_dir": "runs", "name": "default", "default_hp_metric": False},
    },
    "log_every_n_steps": 10,
}


class VtpCLI(LightningCLI):
    """LightningCLI with vtp's checkpoint callbacks, run folders and one-line errors. The data module is linked to
    the model when both are built (``model.init_args.data``, vtp.model.module.DataSource: the robot's layout, the
    statistics, the scene), and the model checks them against each other there, once; the data module then decodes
    the batch keys the model reads."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.link_arguments("data", "model.init_args.data", compute_fn=DataSource.of, apply_on="instantiate")
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        # `checkpoint` keeps the best epoch; last.ckpt (LastCheckpoint, beside it) is rewritten every epoch
        parser.set_defaults({
            "checkpoint.monitor": "val/loss", "checkpoint.mode": "min", "checkpoint.save_last": False,
            "checkpoint.filename": "best-{epoch:03d}-{step:06d}",
        })
        # k-step figures of every test (vtp.training.multistep)
        parser.add_lightning_class_args(RolloutMetrics, "rollouts")
        parser.add_argument("--test_after_fit", type=bool, default=False,
                            help="after fit, test the best checkpoint and print its RMSE "
                                 "beside the persistence baseline")
        parser.add_argument("--predictions", type=str | None, default=None,
                            help="predict: the .npz file to write (default: the run folder's predictions_test.npz)")
        parser.add_argument("--overwrite", type=bool, default=False,
                            help="predict: replace the --predictions file if it exists (refused otherwise)")

    def _config(self):
        """This subcommand's config (the whole one when run=False parsed no subcommand)."""
        return self.config.get(str(self.subcommand), self.config)

    def _parse_ckpt_path(self) -> None:
        """With --ckpt_path, Lightning puts the checkpoint's hyperparameters over the config. The checkpoint is
        checked here, before anything is written: ``last`` and ``best`` become the file they name in the
        checkpoint folder (vtp.training.checkpoints.named_checkpoint), and the file is read weights-only (one
        missing, a folder, damaged or holding code: one line). Then drop what this vtp no longer takes, and
        keep the config's evaluation-only settings (``absent_inputs``): those are the command line's choice,
        not the trained model's."""
        if not self.config.get("subcommand"):
            return
        config = self.config[self.config.subcommand]
        if not config.get("ckpt_path"):
            return
        if config.ckpt_path in NAMED:
            logger = logger_args(config)
            folder = checkpoint_folder((config.get("checkpoint") or {}).get("dirpath"), logger.get("save_dir"),
                                       logger.get("name"), logger.get("version"))
            config.ckpt_path = str(named_checkpoint(config.ckpt_path, folder))
        hparams = dict(read_checkpoint(config.ckpt_path).get("hyper_parameters", {}))
        hparams.pop("_instantiator", None)
        if not hparams:
            return
        chosen = self.config[self.config.subcommand].get("model", {}).get("init_args", {}) or {}
        for key in EVALUATION_HPARAMS:
            hparams[key] = chosen.get(key)
        hparams = current_hparams(hparams, config.ckpt_path)
        if "_class_path" in hparams:
            hparams = {"class_path": hparams.pop("_class_path"), "dict_kwargs": hparams}
        self.config = self.parser.parse_object({self.config.subcommand: {"model": hparams}}, self.config)

    def before_instantiate_classes(self) -> None:
        """Trainer settings out of range are refused before anything starts; a fit resumed from
        runs/NAME/version_N/checkpoints/*.ckpt logs on into version_N."""
        config = self._config()
        check_trainer_ranges(config.get("trainer") or {})
        args = logger_args(config)
        if self.subcommand != "fit" or not config.get("ckpt_path") or not args:
            return
        if args.get("version") is None and args.get("save_dir") is not None:
            args.version = run_version_of(config.ckpt_path, args.save_dir, args.get("name") or "")

    def _instantiate_trainer(self, config: dict, callbacks: list[Callback]) -> Trainer:
        best = next((c for c in callbacks if isinstance(c, ModelCheckpoint)), None)
        extra: list[Callback] = [LastCheckpoint(dirpath=best.dirpath if best else None)]
        if not any(isinstance(c, PredictionFigures) for c in callbacks):  # configure one in trainer.callbacks
            extra.append(PredictionFigures())
        seed = self._config().get("seed_everything")
        if seed is not None and seed is not False:
            extra.append(StepSeed(int(seed)))
        if self.subcommand == "predict":
            chosen = self._config()
            data_root = (chosen.get("data") or {}).get("init_args", {}).get("root")
            extra.append(PredictionWriter(chosen.get("predictions"), overwrite=bool(chosen.get("overwrite")),
                                          inputs=prediction_inputs(chosen.get("ckpt_path"), data_root)))
        plugins = config.get("plugins") or []
        plugins = list(plugins) if isinstance(plugins, (list, tuple)) else [plugins]
        if not any(isinstance(p, CheckpointIO) for p in plugins):  # checkpoints written whole, and read weights-only
            config = {**config, "plugins": [*plugins, AtomicCheckpointIO()]}
        write_hparams_whole(config.get("logger"))
        return super()._instantiate_trainer(config, [*callbacks, *extra])

    def _run_subcommand(self, subcommand: str) -> None:
        """Before a fit writes anything, it is refused in one line if it would train on nothing (a batch larger
        than the training split) or write into an earlier run's folders; then it holds the locks of its run
        folder and checkpoint folder until it ends (vtp.training.run_folder.fit_folders_held): a second fit of
        the same run or the same checkpoint folder, as two `make` processes would start, is refused.

        A full disk in a writer of Lightning's or TensorBoard's own, whose error names no file, is one line
        naming the run folder and its free space."""
        if subcommand == "fit":
            check_training_batches(self.datamodule)
            held = fit_folders_held(self.trainer, self._config().get("ckpt_path"))
        else:
            held = contextlib.nullcontext(run_folder(self.trainer))
        with held as run, quiet_full_disk_in_threads():
            try:
                super()._run_subcommand(subcommand)
            except OSError as err:
                if (line := one_line_os_error(err, folder=run)) is None:
                    raise
                raise line from None

    def instantiate_classes(self) -> None:
        """Build the data module, then the model from it (refused in one line where they do not suit each other),
        say what the model's ``auto`` settings turned off, and have the data module decode what the model reads."""
        try:
            super().instantiate_classes()
        except ValueError as err:
            inner = constructor_error(err)
            if inner is err:
                raise
            raise ConfigError(str(inner)) from inner
        verb = f"vtp {self.subcommand or 'fit'}"
        for name, reason in getattr(self.model, "turned_off", {}).items():
            say(f"{verb}: {AUTO_SETTINGS[name]}: {reason}; set --{AUTO_KEYS[name]} 0 to silence this")
        if isinstance(self.datamodule, ShardDataModule) and isinstance(self.model, PerceptionModule):
            if self.datamodule.keys is None:
                self.datamodule.keys = self.model.batch_keys(self.datamodule.manifest.get("keys"))

    def after_fit(self) -> None:
        if self.config[self.subcommand].get("test_after_fit"):
            # our table below replaces Lightning's, which lists every per-link and per-joint RMSE
            best = self.trainer.checkpoint_callback.best_model_path  # the `checkpoint` callback's, not last.ckpt's
            # fast_dev_run saves no checkpoint: the model as it stands is tested, not one found in the folder
            ckpt_path = None if self.trainer.fast_dev_run else best or "last"
            self.trainer.test(self.model, datamodule=self.datamodule, ckpt_path=ckpt_path, verbose=False)
            self.after_test()

    def after_predict(self) -> None:
        writer = next((c for c in self.trainer.callbacks if isinstance(c, PredictionWriter)), None)
        if writer is not None and writer.written is not None:
            print(f"predictions of the {writer.split} split: {writer.written}")

    def after_test(self) -> None:
        from vtp.evaluation.against_baselines import load_baselines, test_comparison
        from vtp.evaluation.rollout_metrics import step_table

        metrics = {k: float(v) for k, v in self.trainer.callback_metrics.items() if k.startswith("test/")}
        # the contact metrics beside the baselines of the data folder (`vtp baselines`), and a vision model's gap share
        comparison, derived = test_comparison(metrics, getattr(self.datamodule, "root", None), self.model.inputs)
        metrics.update(derived)
        log_dir = self.trainer.log_dir  # None under fast_dev_run, which writes nothing
        if self.trainer.is_global_zero:  # the metrics are all-reduced: every rank holds the same; one writes them
            written = None if log_dir is None else \
                write_text(Path(log_dir) / TEST_METRICS, json.dumps(metrics, indent=1, sort_keys=True))
            print(rmse_table(metrics, self.model.outputs, self.model.layout))
            print(step_table(metrics, baselines=load_baselines(getattr(self.datamodule, "root", None))))
            if comparison:
                print(comparison)
            if written is not None:
                print(f"every metric, per unit group, sensor and channel too: {written}\n")


def logger_args(config):
    """The init_args of the config's logger (a logger named by class_path), which may be set; {} otherwise."""
    logger = (config.get("trainer") or {}).get("logger")
    return (logger.get("init_args") or {}) if hasattr(logger, "init_args") else {}


@rank_zero_only
def say(line: str) -> None:
    """Print a line once, on the first process of a fit of several (DDP starts one per device)."""
    print(line)


def check_trainer_ranges(trainer: dict) -> None:
    """ConfigError for trainer settings that cannot run: ``max_epochs`` 0 or below -1 (-1: no limit, as
    Lightning takes it), ``max_steps`` 0 or below -1, ``log_every_n_steps`` below 1."""
    for key, least in (("max_epochs", 1), ("max_steps", 1)):
        value = trainer.get(key)
        if value is not None and not isinstance(value, bool) and value != -1 and value < least:
            raise ConfigError(f"--trainer.{key} must be an integer >= {least} (or -1: no limit), got {value}")
    value = trainer.get("log_every_n_steps")
    if value is not None and value < 1:
        raise ConfigError(f"--trainer.log_every_n_steps must be an integer >= 1, got {value}")


def check_training_batches(datamodule) -> None:
    """ConfigError for a fit that would train on nothing: the training loader drops an epoch's last partial
    batch, so a batch larger than the training split leaves no batch at all."""
    if not isinstance(datamodule, ShardDataModule):
        return
    samples, size = datamodule.samples("train"), datamodule.batch_size
    if size > samples:
        shards = f" (--data.init_args.train_shards {datamodule.train_shards})" if datamodule.train_shards else ""
        raise ConfigError(f"--data.init_args.batch_size {size} is larger than the {samples} training samples of "
                          f"{datamodule.root}{shards}: an epoch drops its last partial batch, so the fit would train "
                          f"on nothing; give a batch size of at most {samples}")


def prediction_inputs(ckpt_path: str | None, data_root: str | None) -> list[tuple[str, Path]]:
    """What `vtp predict` reads, which its predictions file must not replace: the checkpoint, the data's
    dataset.json and shards."""
    inputs = [("the checkpoint", Path(ckpt_path))] if ckpt_path else []
    if data_root and Path(data_root).is_dir():
        root = Path(data_root)
        inputs += [("the data's dataset.json", root / DATASET_MANIFEST)]
        inputs += [(f"the data's shard {p.name}", p) for p in sorted(root.glob("*.tar"))]
    return inputs


def constructor_error(err: BaseException) -> BaseException:
    """What a model, data or callback constructor raised, out of the union-type error jsonargparse wraps it
    in (which lists every subtype tried and the whole namespace); ``err`` itself if it wraps nothing."""
    inner = err
    while "Does not validate against any of the Union subtypes" in str(inner):
        wrapped = inner.__cause__ or inner.__context__
        if wrapped is None:
            break
        inner = wrapped
    return inner


def rmse_table(metrics: dict, outputs: list[str], layout: Layout) -> str:
    """The test RMSE of each output beside the persistence baseline's, in the units of the robot of ``layout``: a
    modality whose channels have units of their own (proprio) one row per unit group, as no RMSE pools two units."""
    rows = ["| modality | unit | model RMSE | persistence RMSE | gain |", "| --- | --- | --- | --- | --- |"]
    for m in outputs:
        groups = unit_groups(m, layout)
        named = [(g.name, g.unit, unit_rmse_name(g)) for g in groups]
        for label, unit, name in named or [(m, unit_text(m, layout), f"rmse_{m}")]:
            ours, base = metrics.get(f"test/{name}"), metrics.get(f"test/baseline_{name}")
            if ours is None or base is None:
                continue
            rows.append(f"| {label} | {unit} | {ours:.4f} | {base:.4f} | {100 * (1 - ours / base):+.1f}% |")
    return "\n".join(["", "test RMSE against the persistence baseline (s_t+1 = s_t, zero flow):", *rows, ""])


class Interrupted(KeyboardInterrupt):
    """Ctrl-C stopped a run, which Lightning has shut down. ``last``: the last.ckpt it keeps to resume from, and
    ``epoch`` that checkpoint's (None: none kept, or not readable)."""

    def __init__(self, last: Path | None = None, epoch: int | None = None):
        super().__init__(f"{last} kept" if last else "nothing kept")
        self.last, self.epoch = last, epoch


class InterruptNote(Callback):
    """Where a run that Ctrl-C stops keeps its last.ckpt. Lightning calls ``on_exception`` before it shuts the
    run down and exits with ``sys.exit(1)`` (lightning.pytorch.trainer.call), which run_lightning turns into
    the Interrupted this makes."""

    def __init__(self):
        self.fitted = False  # a test, validation or prediction keeps nothing, whatever checkpoint it read
        self.last: Path | None = None

    def setup(self, trainer: Trainer, pl_module, stage: str) -> None:
        self.fitted = self.fitted or stage == "fit"

    def on_exception(self, trainer: Trainer, pl_module, exception: BaseException) -> None:
        last = next((c for c in trainer.callbacks if isinstance(c, LastCheckpoint)), None)
        if isinstance(exception, KeyboardInterrupt) and self.fitted and last is not None and last.best_model_path:
            self.last = Path(last.best_model_path)  # saved by this run, or by the one it resumes

    def interrupted(self) -> Interrupted:
        if self.last is None or not self.last.is_file():
            return Interrupted()
        try:
            epoch = read_checkpoint(self.last).get("epoch")
        except CheckpointError:
            epoch = None
        return Interrupted(self.last, epoch)


def run_lightning(args: list[str] | None, run: bool = True, callbacks: list | None = None,
                  cli: type[VtpCLI] = VtpCLI) -> VtpCLI:
    """Parse ``args`` (None: ``sys.argv[1:]``) like the command line and run; ``callbacks`` (objects) join
    those of the config; ``cli``: VtpCLI or a subclass of it (one that only parses, say).

    A bad argument raises jsonargparse's ArgumentError (vtp.training.argument_errors words it in one line)
    instead of printing the whole usage and exiting; Ctrl-C raises Interrupted, with SIGINT's handler given
    back (Lightning ignores SIGINT after a Ctrl-C)."""
    note = InterruptNote()
    defaults = dict(TRAINER_DEFAULTS, callbacks=[*(callbacks or []), note])
    handler = signal.getsignal(signal.SIGINT)
    try:
        return cli(
            PerceptionModule,
            ShardDataModule,
            subclass_mode_model=True,
            subclass_mode_data=True,
            trainer_defaults=defaults,
            save_config_callback=RunConfig,
            save_config_kwargs={"overwrite": True},
            parser_kwargs={"exit_on_error": False},
            args=args,
            run=run,
            auto_configure_optimizers=False,
        )
    except SystemExit as stop:
        if not isinstance(stop.__context__, KeyboardInterrupt):
            raise
        interrupted = note.interrupted()
        if handler is not None:  # None: a handler not set from Python, which Python cannot set back
            signal.signal(signal.SIGINT, handler)
        raise interrupted from None
