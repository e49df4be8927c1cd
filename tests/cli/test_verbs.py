"""The one table of verbs (vtp.cli.verbs): `vtp --help`, the dispatch and the command reference list the same
verbs, and `vtp --help` stays light and quiet."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from vtp.cli import main
from vtp.cli.verbs import VERBS, entries, page_of, resolve, usage

from conftest import REPO


def test_each_verb_of_the_table_dispatches_to_a_function_of_its_own():
    for entry in entries():
        typed, verb, rest = resolve([*entry.name.split(), "--flag"])
        assert (typed, verb, rest) == (entry.name, entry.verb, ["--flag"])
        run = getattr(importlib.import_module(verb.module), verb.function)
        assert callable(run), entry.name
    assert resolve(["no-such-verb"]) is None


def test_the_help_lists_the_verbs_of_the_table_and_no_other(capsys):
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    assert text == usage() + "\n"
    commands = text[text.index("commands:\n"):text.index("\nexamples:")].splitlines()[1:]
    names = [line[2:].split("  ")[0] for line in commands if not line.startswith(" " * 21)]  # name, 2 blanks, summary
    listed = [name for field in names for name in field.split(" | ")]
    shown = {entry.name for entry in entries() if entry.verb.in_usage}
    assert sorted(listed) == sorted(shown)
    hidden = {entry.name for entry in entries() if not entry.verb.in_usage}
    assert all(f"  {name} " not in text for name in hidden)
    assert max(len(line) for line in text.splitlines()) <= 80  # a terminal's width, and the docs' code column


def test_every_verb_names_a_page_of_the_command_reference():
    pages = {p.stem for p in (REPO / "docs" / "reference" / "commands").glob("*.md")}
    for entry in entries():
        assert page_of(entry) in pages, entry.name
    assert len({verb.name for verb in VERBS}) == len(VERBS)


def test_an_unknown_verb_is_one_line_and_the_usage(capsys):
    assert main(["no-such-verb"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vtp: unknown command 'no-such-verb'\n\n" + usage())


def test_the_help_imports_nothing_heavy():
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c", "from vtp.cli import main; main(['--help'])"],
                          capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 0
    imported = {line.rsplit("|", 1)[-1].strip() for line in proc.stderr.splitlines() if line.startswith("import time:")}
    heavy = {name for name in imported if name.split(".")[0] in ("torch", "numpy", "lightning", "optuna", "yaml")}
    assert not heavy, sorted(heavy)


@pytest.mark.parametrize("args, code", [(["--help"], 141), (["data", "verify", "--help"], 0)])
def test_a_closed_pipe_ends_the_command_without_a_traceback(args, code):
    """`vtp --help | head -1`: the reader is gone before vtp writes; exit 141 (128 + SIGPIPE), nothing on stderr
    (argparse's own help ignores the closed pipe and exits 0)."""
    proc = subprocess.Popen([sys.executable, "-m", "vtp.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=REPO)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == code and err == "", err
