"""The `vtp` command: one `main(args)` for the console script and the tests alike."""

from __future__ import annotations

import argparse
import importlib
import sys

USAGE = """usage: vtp COMMAND [options]

commands:
  data               simulate the soft finger and write webdataset shards
  data preview       a PNG strip of one episode: frames, flow, force
  data verify        check each shard's samples and sha256 against dataset.json
  data merge         a dataset's training split plus recorded control episodes
  data floor         the next-force RMSE no model of these sensors can beat
  data import        your own robot's episodes (HDF5, npz, LeRobot) as a dataset
  data export        a dataset's episodes as HDF5 (robomimic's layout) or npz
  baselines          fit persistence, Ridge, MLP and privileged baselines
  fit                train a model
  validate | test | predict
                     evaluate a checkpoint (--ckpt_path ...)
  analyze            interpret a checkpoint: its latent spaces, its generation
  export             a checkpoint's predictor as one ONNX or TorchScript file
  sweep              run an Optuna study
  report             the paper's RMSE figure and MI table from a study
  compare            finished runs side by side: what differed, their figures
  data-curve         test RMSE against training samples, runs beside baselines
  control            model-predictive control with a checkpoint and baselines

examples:
  vtp data --config configs/data/small.yaml --out data/small
  vtp fit --config configs/vision_prop.yaml --data.init_args.root data/small
  vtp data import --format hdf5 FILE --mapping MAP --out DIR
  vtp export --ckpt_path CKPT --format onnx
  vtp sweep --config sweeps/paper_grid.yaml
  vtp control --ckpt_path CKPT --task touch avoid

`vtp COMMAND --help` tells more.
"""

LIGHTNING = ("fit", "validate", "test", "predict")
# command -> the module whose main(argv) runs it
COMMANDS = {"data": "vtp.cli.data", "baselines": "vtp.evaluation.baselines", "analyze": "vtp.cli.analyze", "export": "vtp.inference.export",
            "sweep": "vtp.study.run", "compare": "vtp.evaluation.run_comparison", "control": "vtp.cli.control", "report": "vtp.study.report",
            "data-curve": "vtp.evaluation.data_curve"}


def one_line(err: BaseException) -> str:
    """The error's own message: a loader worker's error comes back as "Caught X in DataLoader worker process N"
    with the worker's traceback, whose last line is "module.X: message"."""
    text = str(err).strip()
    if text.startswith("Caught ") and "\n" in text:
        text = text.splitlines()[-1].split(": ", 1)[-1]
    return text


SUBCOMMANDS = {"data": ("preview", "verify", "merge", "floor", "import", "export"), "analyze": ("latent", "generative")}


def _verb(command: str, rest: list[str]) -> str:
    """The verb as the user typed it, for an error line: ``vtp data merge``, ``vtp fit``."""
    sub = rest[0] if rest and rest[0] in SUBCOMMANDS.get(command, ()) else None
    return f"vtp {command}" + (f" {sub}" if sub else "")


def main(args: list[str] | None = None) -> int:
    from_command_line = args is None
    args = list(sys.argv[1:] if args is None else args)
    if not args or args[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    command, rest = args[0], args[1:]
    try:
        if command in LIGHTNING:
            return _lightning(command, rest, from_command_line)
        if command in COMMANDS:  # imported on use: `vtp data` need not load torch, `vtp --help` nothing
            return _other(command, rest)
    except KeyboardInterrupt as err:  # Ctrl-C that the verb did not report itself (`vtp data` says what it kept)
        # on a line of its own: the terminal's "^C" and a progress bar the verb drew leave the cursor after them
        print(f"\n{_verb(command, rest)}: interrupted; {_kept(command, err)}", file=sys.stderr)
        return 130
    print(f"vtp: unknown command '{command}'\n\n{USAGE}", file=sys.stderr)
    return 2


def _lightning(command: str, rest: list[str], from_command_line: bool) -> int:
    from vtp.core.config import ConfigError
    from vtp.core.files import OutputError, one_line_os_error
    from vtp.data.datamodule import CorruptShardError
    from vtp.data.integrity import ManifestError
    from vtp.model.checkpoint import CheckpointError
    from vtp.training.argument_errors import argument_error_line
    from vtp.training.lightning_cli import run_lightning

    try:
        run_lightning(None if from_command_line else [command, *rest])  # LightningCLI reads sys.argv itself
    except argparse.ArgumentError as err:  # a bad option or config value, as jsonargparse raised it
        print(f"vtp {command}: error: {argument_error_line(err)}; see vtp {command} --help", file=sys.stderr)
        return 2
    except (ConfigError, CheckpointError, CorruptShardError, ManifestError, FloatingPointError,  # bad input,
            OutputError) as err:  # a diverged loss, an output refused, a full disk
        print(f"vtp {command}: error: {one_line(err)}", file=sys.stderr)
        return 2
    except OSError as err:  # a full disk in a writer of Lightning's or TensorBoard's own
        if (line := one_line_os_error(err)) is None:
            raise
        print(f"vtp {command}: error: {line}", file=sys.stderr)
        return 2
    return 0


def _other(command: str, rest: list[str]) -> int:
    from vtp.core.files import one_line_os_error

    try:
        return importlib.import_module(COMMANDS[command]).main(rest)
    except Exception as err:  # what a verb did not report itself: a full disk, an output refused, a bad checkpoint
        line = one_line_os_error(err)
        checkpoint = sys.modules.get("vtp.model.checkpoint")  # loaded where a verb read a checkpoint
        if line is None and checkpoint is not None and isinstance(err, checkpoint.CheckpointError):
            line = str(err)
        if line is None:
            raise
        print(f"{_verb(command, rest)}: error: {line}", file=sys.stderr)
        return 2


def _kept(command: str, err: KeyboardInterrupt) -> str:
    """What an interrupted verb kept and how to go on: a fit names its last checkpoint (the Interrupted of
    vtp.training.lightning_cli, loaded wherever a Lightning verb ran)."""
    lightning = sys.modules.get("vtp.training.lightning_cli")
    if lightning is not None and isinstance(err, lightning.Interrupted) and err.last is not None:
        of_epoch = "" if err.epoch is None else f" of epoch {err.epoch}"
        return (f"{err.last.name}{of_epoch} kept in {err.last.parent}, rerun the same command with "
                f"--ckpt_path {err.last} to resume")
    return "nothing kept, rerun the same command" if command in LIGHTNING else "rerun the same command"


if __name__ == "__main__":
    sys.exit(main())
