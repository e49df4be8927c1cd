"""The verbs of `vtp`: one table, from which `vtp --help`, the dispatch and the command reference are made.

Each verb is a `Verb`: its name, the function that runs it (``module:function``, called with the arguments after
the verb and returning the exit code), its line in `vtp --help` and the page of the command reference
(docs/reference/commands/PAGE.md) that documents it. A group (`vtp data`, `vtp analyze`) holds its subcommands,
which take its page unless they name their own. This module imports nothing of vtp and nothing heavy:
`vtp --help` reads it alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

# the column the verbs' summaries start at in `vtp --help`; a longer name gets a line of its own
SUMMARY_COLUMN = 21


@dataclass(frozen=True)
class Verb:
    """One verb of `vtp`.

    Args:
        name: what the user types: ``data``, ``merge`` (a subcommand: its name within its group).
        run: ``module:function`` that runs it, ``function(argv) -> int`` (the exit code); imported only when the
            verb runs. A Lightning verb's is ``run_lightning``'s, which takes the verb too.
        summary: its line in `vtp --help`; verbs next to each other with the same summary share one line
            (``validate | test | predict``).
        page: the page of docs/reference/commands/ (its stem) that documents it; a subcommand's, its group's
            where empty.
        subcommands: a group's verbs (``vtp data merge``).
        lightning: one of LightningCLI's subcommands (`vtp fit`, ...), which read their arguments themselves.
        in_usage: whether `vtp --help` lists it (a group's own help may list its subcommands instead).
    """

    name: str
    run: str
    summary: str
    page: str = ""
    subcommands: tuple[Verb, ...] = ()
    lightning: bool = False
    in_usage: bool = True

    @property
    def module(self) -> str:
        return self.run.partition(":")[0]

    @property
    def function(self) -> str:
        return self.run.partition(":")[2] or "main"


LIGHTNING_RUN = "vtp.training.lightning_cli:run_lightning"

VERBS: tuple[Verb, ...] = (
    Verb("data", "vtp.cli.data:generate", "simulate the soft finger and write webdataset shards", page="data",
         subcommands=(
             Verb("preview", "vtp.cli.data:preview", "a PNG strip of one episode: frames, flow, force"),
             Verb("verify", "vtp.cli.data:verify", "check each shard's samples and sha256 against dataset.json"),
             Verb("upgrade", "vtp.cli.data:upgrade", "record an older dataset's layout and shard sha256s"),
             Verb("merge", "vtp.cli.data:merge", "a dataset's training split plus recorded control episodes"),
             Verb("floor", "vtp.cli.data:floor", "the next-force RMSE no model of these sensors can beat"),
             Verb("import", "vtp.cli.data_import:import_main",
                  "your own robot's episodes (HDF5, npz, LeRobot) as a dataset"),
             Verb("export", "vtp.cli.data_import:export_main",
                  "a dataset's episodes as HDF5 (robomimic's layout) or npz"),
         )),
    Verb("baselines", "vtp.cli.baselines:main", "fit persistence, Ridge, MLP and privileged baselines",
         page="evaluation"),
    Verb("fit", LIGHTNING_RUN, "train a model", page="training", lightning=True),
    *(Verb(name, LIGHTNING_RUN, "evaluate a checkpoint (--ckpt_path ...)", page="training", lightning=True)
      for name in ("validate", "test", "predict")),
    Verb("analyze", "vtp.cli.analyze:main", "interpret a checkpoint: its latent spaces, its generation",
         page="analyze", subcommands=(
             Verb("latent", "vtp.cli.analyze:latent_main",
                  "mutual information, t-SNE, PCA of the latent spaces", in_usage=False),
             Verb("generative", "vtp.cli.analyze:generative_main",
                  "sampling stability, action probes, rollouts, feature importance", in_usage=False),
         )),
    Verb("export", "vtp.cli.export:main", "a checkpoint's predictor as one ONNX or TorchScript file", page="export"),
    Verb("sweep", "vtp.cli.sweep:main", "run an Optuna study", page="sweeps"),
    Verb("report", "vtp.cli.report:main", "the paper's RMSE figure and MI table from a study", page="sweeps"),
    Verb("compare", "vtp.cli.compare:main", "finished runs side by side: what differed, their figures",
         page="evaluation"),
    Verb("data-curve", "vtp.cli.data_curve:main", "test RMSE against training samples, runs beside baselines",
         page="evaluation"),
    Verb("budget", "vtp.cli.budget:main", "the next force's error budget: state, history, capacity",
         page="evaluation"),
    Verb("control", "vtp.cli.control:main", "model-predictive control with a checkpoint and baselines",
         page="control"),
)

EXAMPLES = """\
examples:
  vtp data --config configs/data/small.yaml --out data/small
  vtp fit --config configs/vision_prop.yaml --data.init_args.root data/small
  vtp data import --format hdf5 FILE --mapping MAP --out DIR
  vtp export --ckpt_path CKPT --format onnx
  vtp sweep --config sweeps/paper_grid.yaml
  vtp control --ckpt_path CKPT --task touch avoid
"""


class Entry(NamedTuple):
    """A verb as the user types it, its whole name (``data merge``), its Verb and its group's (None: it is one)."""

    name: str
    verb: Verb
    group: Verb | None


def entries() -> list[Entry]:
    """Every verb and subcommand, in the table's order: a group, then its subcommands."""
    out = []
    for verb in VERBS:
        out.append(Entry(verb.name, verb, None))
        out += [Entry(f"{verb.name} {sub.name}", sub, verb) for sub in verb.subcommands]
    return out


def page_of(entry: Entry) -> str:
    """The page of the command reference that documents ``entry`` (its stem)."""
    return entry.verb.page or (entry.group.page if entry.group else "")


def find(command: str) -> Verb | None:
    """The top-level verb named ``command``, or None."""
    return next((verb for verb in VERBS if verb.name == command), None)


def resolve(args: list[str]) -> tuple[str, Verb, list[str]] | None:
    """What ``args`` (after `vtp`) run: the verb as typed (``data merge``), its Verb, the arguments it gets; None
    for an unknown command."""
    verb = find(args[0]) if args else None
    if verb is None:
        return None
    rest = args[1:]
    sub = next((s for s in verb.subcommands if rest and rest[0] == s.name), None)
    if sub is not None:
        return f"{verb.name} {sub.name}", sub, rest[1:]
    return verb.name, verb, rest


def usage() -> str:
    """`vtp --help`: the verbs the table lists in it, then the examples."""
    lines: list[str] = []
    shown = [(entry.name, entry.verb.summary) for entry in entries() if entry.verb.in_usage]
    i = 0
    while i < len(shown):
        names, summary = [shown[i][0]], shown[i][1]
        while i + len(names) < len(shown) and shown[i + len(names)][1] == summary:
            names.append(shown[i + len(names)][0])
        i += len(names)
        name = " | ".join(names)
        if len(name) < SUMMARY_COLUMN - 2:
            lines.append(f"  {name:<{SUMMARY_COLUMN - 2}}{summary}")
        else:
            lines += [f"  {name}", " " * SUMMARY_COLUMN + summary]
    return "\n".join(["usage: vtp COMMAND [options]", "", "commands:", *lines, "", EXAMPLES,
                      "`vtp COMMAND --help` tells more.", ""])
