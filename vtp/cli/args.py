"""Command-line parsing for vtp's argparse verbs: a bad option is one line and exit 2, before any work.

Only the commands (vtp.cli) parse arguments: the library below them takes values and raises exceptions.

``ArgumentParser`` is argparse's, except that an error prints ``PROG: error: MESSAGE`` alone (no usage
block; ``--help`` still shows it). ``integer(min=..., max=...)`` and ``number(min=..., gt=..., max=...)`` are
``type=`` functions that check a value's range as it is parsed; a maximum comes with the reason for it, which
its error line gives::

    p.add_argument("--threads", type=integer(min=1, max=cpu_limit(), why="..."), default=1)
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable

PER_CPU = 4  # threads, or worker processes, a verb starts per CPU at most: more only take turns on the CPUs


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (`{self.prog} --help` lists the options)\n")


def cpus() -> int:
    """The CPUs this process may run on (its affinity, where the system keeps one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def cpu_limit() -> int:
    """The most threads (or worker processes) a verb starts on this machine: PER_CPU per CPU."""
    return PER_CPU * cpus()


def per_cpu_reason() -> str:
    """Why ``cpu_limit()`` is the maximum, for a ``why=``."""
    return f"{PER_CPU} per CPU, of the {cpus()} this process may use"


def _problem(value: float, text: str, min: float | None, gt: float | None, max: float | None,
             why: str | None) -> str | None:
    if min is not None and value < min:
        return f"must be at least {min}, got {text}"
    if gt is not None and not value > gt:
        return f"must be greater than {gt}, got {text}"
    if max is not None and value > max:
        return f"{text} is above the maximum {max}" + (f" ({why})" if why else "")
    return None


def integer(min: int | None = None, gt: int | None = None, max: int | None = None,
            why: str | None = None) -> Callable[[str], int]:
    """An argparse type: an integer of at least ``min`` (greater than ``gt``) and at most ``max``, which ``why``
    explains."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if (problem := _problem(value, str(value), min, gt, max, why)) is not None:
            raise argparse.ArgumentTypeError(problem)
        return value

    parse.__name__ = "integer"
    return parse


def number(min: float | None = None, gt: float | None = None, max: float | None = None,
           why: str | None = None) -> Callable[[str], float]:
    """An argparse type: a finite number of at least ``min`` (greater than ``gt``) and at most ``max``, which
    ``why`` explains."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
        if (problem := _problem(value, text, min, gt, max, why)) is not None:
            raise argparse.ArgumentTypeError(problem)
        return value

    parse.__name__ = "number"
    return parse


def comma_list(kind: Callable[[str], float]) -> Callable[[str], str]:
    """An argparse type: a comma-separated list (``1,2,4``), each value checked by ``kind``; the text
    itself is returned, for the verb to split as before."""
    def parse(text: str) -> str:
        values = [t.strip() for t in text.split(",") if t.strip()]
        if not values:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
        for v in values:
            kind(v)
        return text

    parse.__name__ = "list"
    return parse
