"""A sweep's LightningCLI keys checked by `vtp fit`'s own parser before any trial runs.

A key the fit does not take (`fixed: {trainer.bogus: 1}`) would fail every trial once the sweep runs; `vtp sweep`
(and its `--dry_run`) parses each modality's fit arguments first, building and running nothing, and refuses
the sweep in one line that names the key and where it came from.
"""

from __future__ import annotations

import argparse
from typing import Any

from lightning.pytorch.cli import LightningArgumentParser

from vtp.study.definition import MODALITY, Sweep, SweepError
from vtp.study.trial import fit_command, fit_configs, fit_overrides, lone_argv
from vtp.training.argument_errors import argument_error_line
from vtp.training.lightning_cli import VtpCLI, run_lightning


class _Parsed(Exception):
    """Raised once the arguments are parsed: it ends the CLI's constructor before it builds anything."""


class ParseOnly(VtpCLI):
    """`vtp fit`'s LightningCLI that parses its arguments and stops there: no model, data or trainer is built and
    nothing runs (an argument it refuses raises argparse.ArgumentError, as run_lightning's parser does)."""

    def parse_arguments(self, parser: LightningArgumentParser, args) -> None:
        super().parse_arguments(parser, args)
        raise _Parsed


def refusal(argv: list[str]) -> str | None:
    """What `vtp ARGV` (a fit) refuses, in one line; None where the fit's parser takes every argument."""
    try:
        with lone_argv():
            run_lightning(argv, cli=ParseOnly)
    except _Parsed:
        return None
    except argparse.ArgumentError as err:
        return argument_error_line(err)
    raise AssertionError("ParseOnly always ends in _Parsed or an ArgumentError")


def first_value(spec: dict):
    """A value the search space can give ``spec``'s key: its first choice, or its low end."""
    if spec["type"] == "categorical":
        return spec["choices"][0]
    return float(spec["low"]) if spec["type"] == "float" else int(spec["low"])


def origin(sweep: Sweep, key: str, modality: str | None) -> str:
    """Where a trial's override ``key`` comes from, for an error line: its section of the sweep file, or --set."""
    if key in sweep.space:
        return f"space key {key}"
    if modality is not None and key in sweep.modalities[modality]["overrides"]:
        return f"modalities.{modality}.{key.rsplit('.', 1)[-1]}"
    if key in (sweep.raw.get("fixed") or {}):
        return f"fixed key {key}"
    return f"--set {key}"


def check_fit_keys(sweep: Sweep) -> None:
    """SweepError naming the first config file or override key of ``sweep`` that `vtp fit` refuses.

    One parse per modality (each takes its own config files): its configs, `fixed` and `--set`, its inputs and
    outputs, one value of each searched key. Where that is refused, the configs alone and then the overrides
    one by one, in the order the fit takes them, find the one at fault."""
    trial_dir, where = sweep.out / "trial_NNNN", sweep.source or "the sweep definition"
    for modality in (sweep.space[MODALITY]["choices"] if MODALITY in sweep.space else [None]):
        params = {key: first_value(spec) for key, spec in sweep.space.items()}
        if modality is not None:
            params[MODALITY] = modality
        configs, overrides = fit_configs(sweep, params), fit_overrides(sweep, params)
        if refusal(fit_command(configs, overrides, trial_dir)) is None:
            continue
        if (reason := refusal(fit_command(configs, {}, trial_dir))) is not None:
            of = f" (modality {modality})" if modality is not None else ""
            raise SweepError(f"{where}: `vtp fit` refuses the config file(s) {', '.join(map(str, configs))}{of}: "
                             f"{reason}")
        given: dict[str, Any] = {}
        for key, value in overrides.items():
            given[key] = value
            if (reason := refusal(fit_command(configs, given, trial_dir))) is not None:
                raise SweepError(f"{where}: {origin(sweep, key, modality)}: `vtp fit` refuses it ({reason}); "
                                 "`vtp fit --help` lists the keys it takes")
