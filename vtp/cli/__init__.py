"""The `vtp` command: one `main(args)` for the console script and the tests alike.

The verbs are the table `VERBS` of `vtp.cli.verbs`, from which `vtp --help`, this dispatch and the command
reference (docs/gen_cli_reference.py) are made. A verb's module is imported only when it runs: `vtp --help`
imports nothing heavy. Each verb (group) has one module here, which builds its parser, calls the library,
prints, and returns the exit code; the library returns values and raises exceptions, which the module turns
into one line (``vtp VERB: error: ...``) and exit 2.

A new verb is one entry in `VERBS` (its name, ``module:function``, its line in `vtp --help`, the page of
docs/reference/commands/ that documents it) and one module `vtp/cli/VERB.py` with ``main(argv) -> int``; the
command reference then shows its `--help` on that page.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from vtp.cli.verbs import Verb, resolve, usage


def one_line(err: BaseException) -> str:
    """The error's own message: a loader worker's error comes back as "Caught X in DataLoader worker process N"
    with the worker's traceback, whose last line is "module.X: message"."""
    text = str(err).strip()
    if text.startswith("Caught ") and "\n" in text:
        text = text.splitlines()[-1].split(": ", 1)[-1]
    return text


def main(args: list[str] | None = None) -> int:
    from_command_line = args is None
    args = list(sys.argv[1:] if args is None else args)
    try:
        code = _run(args, from_command_line)
        sys.stdout.flush()  # here, where a closed pipe (`vtp --help | head -1`) can still be told from a fault
    except BrokenPipeError:  # the reader of stdout has gone: nothing more to say, and no traceback
        _silence_stdout()
        return 141  # 128 + SIGPIPE, as a shell reports a command that a closed pipe stopped
    return code


def _run(args: list[str], from_command_line: bool) -> int:
    if not args or args[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    found = resolve(args)
    if found is None:
        print(f"vtp: unknown command '{args[0]}'\n\n{usage()}", file=sys.stderr)
        return 2
    typed, verb, rest = found
    try:
        if verb.lightning:
            return _lightning(typed, verb, rest, from_command_line)
        return _other(typed, verb, rest)
    except KeyboardInterrupt as err:  # Ctrl-C that the verb did not report itself (`vtp data` says what it kept)
        # on a line of its own: the terminal's "^C" and a progress bar the verb drew leave the cursor after them
        print(f"\nvtp {typed}: interrupted; {_kept(verb, err)}", file=sys.stderr)
        return 130


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush finds no closed pipe either."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # not a file of its own (a test's captured stdout)
        pass


def _lightning(command: str, verb: Verb, rest: list[str], from_command_line: bool) -> int:
    from vtp.core.config import ConfigError
    from vtp.core.files import OutputError, one_line_os_error
    from vtp.data.datamodule import CorruptShardError
    from vtp.data.integrity import ManifestError
    from vtp.model.checkpoint import CheckpointError
    from vtp.training.argument_errors import argument_error_line

    run_lightning = getattr(importlib.import_module(verb.module), verb.function)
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


def _other(typed: str, verb: Verb, rest: list[str]) -> int:
    from vtp.core.files import one_line_os_error

    try:
        return getattr(importlib.import_module(verb.module), verb.function)(rest)
    except Exception as err:  # what a verb did not report itself: a full disk, an output refused, a bad checkpoint
        line = one_line_os_error(err)
        checkpoint = sys.modules.get("vtp.model.checkpoint")  # loaded where a verb read a checkpoint
        if line is None and checkpoint is not None and isinstance(err, checkpoint.CheckpointError):
            line = str(err)
        if line is None:
            raise
        print(f"vtp {typed}: error: {line}", file=sys.stderr)
        return 2


def _kept(verb: Verb, err: KeyboardInterrupt) -> str:
    """What an interrupted verb kept and how to go on: a fit names its last checkpoint (the Interrupted of
    vtp.training.lightning_cli, loaded wherever a Lightning verb ran)."""
    lightning = sys.modules.get("vtp.training.lightning_cli")
    if lightning is not None and isinstance(err, lightning.Interrupted) and err.last is not None:
        of_epoch = "" if err.epoch is None else f" of epoch {err.epoch}"
        return (f"{err.last.name}{of_epoch} kept in {err.last.parent}, rerun the same command with "
                f"--ckpt_path {err.last} to resume")
    return "nothing kept, rerun the same command" if verb.lightning else "rerun the same command"


if __name__ == "__main__":
    sys.exit(main())
