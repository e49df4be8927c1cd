"""The site's own tools: docs/check_markdown.py, which finds the lists Python-Markdown flattens, and the checks of
docs/gen_cli_reference.py, which puts every verb of `vtp` on one page of the command reference.

The checker is held against Python-Markdown itself: each sample it flags renders flattened, and each it passes
renders as written.
"""

from __future__ import annotations

import hashlib
import importlib.util
import subprocess
import sys

import pytest
import yaml

from conftest import REPO

DOCS = REPO / "docs"
CHECKER = DOCS / "check_markdown.py"
EXTENSIONS = ["admonition", "pymdownx.details", "pymdownx.superfences", "tables"]


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, DOCS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check(*paths) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(CHECKER), *map(str, paths)], capture_output=True, text=True, cwd=REPO)


def sha256(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# a list Python-Markdown renders otherwise than written, the line the checker names, and the list as the checker's
# line says to write it
FLAWED = {
    "nested 2 under a bullet": ("- one\n  - a\n  - b\n- two\n", 2, "- one\n    - a\n    - b\n- two\n"),
    "nested 3 under a number": ("1. one\n   - a\n2. two\n", 2, "1. one\n    - a\n2. two\n"),
    "nested 2 after a blank line": ("- one\n\n  - a\n", 3, "- one\n\n    - a\n"),
    "a list right after a paragraph": ("Some text:\n- a\n- b\n", 2, "Some text:\n\n- a\n- b\n"),
    "nested 2 in an admonition": ("!!! note\n\n    - one\n      - a\n", 4, "!!! note\n\n    - one\n        - a\n"),
}
# Markdown that renders as written, though it looks like the above
FINE = {
    "a continued item": "- one that goes\n  on and on\n- two\n",
    "a list in a fenced block": "```text\nSome text:\n- a\n  - b\n```\n",
    "an indented code block": "Text.\n\n    - not a list\n      - at all\n",
    "after a heading": "## Heading\n- a\n- b\n",
}


def checked(text: str, tmp_path) -> subprocess.CompletedProcess:
    """The checker's run over ``text`` as a page, which it leaves as it was."""
    page = tmp_path / "page.md"
    page.write_text(text)
    before = sha256(page)
    proc = check(page)
    assert sha256(page) == before
    return proc


@pytest.mark.parametrize("name", FLAWED)
def test_the_checker_names_each_list_python_markdown_flattens(name, tmp_path):
    import markdown

    flawed, line, fixed = FLAWED[name]
    assert markdown.markdown(flawed, extensions=EXTENSIONS) != markdown.markdown(fixed, extensions=EXTENSIONS)
    proc = checked(flawed, tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    found = proc.stdout.splitlines()[0]
    assert found.startswith(f"{tmp_path / 'page.md'}:{line}: ") and ("indent it" in found or "blank line" in found)
    assert (checked(fixed, tmp_path).returncode, checked(fixed, tmp_path).stdout) == (0, "")


@pytest.mark.parametrize("name", FINE)
def test_the_checker_passes_what_renders_as_written(name, tmp_path):
    assert (checked(FINE[name], tmp_path).returncode, checked(FINE[name], tmp_path).stdout) == (0, "")


def test_the_site_pages_have_no_flattened_list():
    proc = check()
    assert (proc.returncode, proc.stdout) == (0, "")


def test_the_checker_names_a_missing_path_in_one_line(tmp_path):
    proc = check(tmp_path / "nowhere.md")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"check_markdown: error: no such file or folder: {tmp_path / 'nowhere.md'} (give pages or folders of them)"]


def nav() -> list:
    return yaml.safe_load((REPO / "mkdocs.yml").read_text())["nav"]


def test_every_verb_is_on_one_page_of_the_command_reference():
    from vtp.cli.verbs import entries

    pages = load("gen_cli_reference").verb_pages(nav())
    verbs = [verb for page in pages for verb in page.verbs]
    assert len(verbs) == len(set(verbs))
    assert set(verbs) == {entry.name for entry in entries()}


def drop(items: list, path: str) -> list:
    """A nav without the entry of ``path``."""
    out = []
    for item in items:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        if isinstance(value, list):
            out.append({next(iter(item)): drop(value, path)})
        elif value != path:
            out.append(item)
    return out


def test_a_page_of_verbs_missing_from_the_nav_fails_the_build():
    generator = load("gen_cli_reference")
    with pytest.raises(RuntimeError, match=r"missing from mkdocs.yml's nav: \['reference/commands/control.md'\]"):
        generator.verb_pages(drop(nav(), "reference/commands/control.md"))


def test_sphinx_roles_in_the_help_read_as_the_names_they_stand_for():
    plain = load("gen_cli_reference").plain
    text = ("  --trainer.logger LOGGER  (see :paramref:`~lightning.pytorch.trainer.trainer.Trainer.logger`)  \n"
            "        Default: ``True``, a :class:`datetime.timedelta` or :meth:`~Module.log`\n")
    assert plain(text) == ("  --trainer.logger LOGGER  (see logger)\n"
                           "        Default: True, a datetime.timedelta or log")
