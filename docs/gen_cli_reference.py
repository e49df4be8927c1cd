"""Build the command reference from vtp's table of verbs and each verb's own `--help`, when the site is built.

Run by mkdocs-gen-files (mkdocs.yml). The verbs are the table `VERBS` of `vtp.cli.verbs`, which also names the
page of reference/commands/ that documents each (``page``). Each such page holds what is written about its verbs
by hand, and in its front matter a ``description`` of what they are for; this script appends to it a section
per verb, in the table's order, with the help that verb prints. The overview, reference/cli.md, gets a table of
those pages, in the order of the site's nav, and `vtp --help`.

The help comes from one child Python process that calls `vtp.cli.main()` for every verb with
`sys.argv = ["vtp", VERB..., "--help"]`, exactly as the console script does, at the width of the page's code
column; it is never copied by hand. The help of Lightning's verbs, hundreds of lines, is folded away (the page
says what people set). The build fails if a verb's help fails, if a verb's page is missing or not in the nav,
or if a page of reference/commands/ documents no verb.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from mkdocs.utils.meta import get_data

from vtp.cli.verbs import Entry, entries, page_of

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
OVERVIEW = "reference/cli.md"
PAGES = "reference/commands/"  # the pages of verbs, under docs/
EDIT = "docs/gen_cli_reference.py"
# argparse wraps its help to $COLUMNS - 2 characters: 80, what a code block of the page's column shows whole
COLUMNS = "82"
# Sphinx roles in Lightning's docstrings (:class:`~a.b.C`, :paramref:`...`) and reST literals (``True``): the
# help is shown as code, where a role would read as written
ROLE = re.compile(r":[a-z]+:`(~?)([^`]+)`")
LITERAL = re.compile(r"``([^`]+)``")

CHILD = r"""
import contextlib, io, json, sys
from vtp.cli import main

result, verbs = sys.argv[1], json.loads(sys.argv[2])
out = {}
for verb in verbs:
    sys.argv = ["vtp", *verb.split(), "--help"]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        try:
            code = main()
        except SystemExit as stop:
            code = stop.code
    out[verb] = {"code": code or 0, "text": buf.getvalue()}
with open(result, "w") as fh:
    json.dump(out, fh)
"""


class Page:
    """A page of verbs: its path under docs/, its title, what its verbs are for (front matter ``description``,
    which is also the page's HTML description), and the verbs of the table it documents, in the table's order."""

    def __init__(self, path: str, verbs: list[Entry]):
        self.path = path
        body, meta = get_data((DOCS / path).read_text(encoding="utf-8"))
        self.entries = verbs
        self.verbs = [entry.name for entry in verbs]
        self.description = str(meta.get("description") or "")
        if "commands" in meta:
            raise RuntimeError(f"docs/{path}: front matter `commands:` is gone; the table VERBS of vtp/cli/verbs.py "
                               f"names each verb's page ({EDIT})")
        if not self.description:
            raise RuntimeError(f"docs/{path} needs front matter `description: ...` ({EDIT})")
        if not self.verbs:
            raise RuntimeError(f"docs/{path} documents no verb: no verb of VERBS (vtp/cli/verbs.py) has page "
                               f"'{Path(path).stem}'; give it one, or remove the page")
        self.title = next((line[2:].strip() for line in body.splitlines() if line.startswith("# ")), path)


def nav_files(nav: list) -> list[str]:
    """The page files of a mkdocs nav, in its order."""
    files = []
    for item in nav:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        files += nav_files(value) if isinstance(value, list) else [value]
    return files


def verb_pages(nav: list) -> list[Page]:
    """The nav's pages of verbs, each with the verbs of the table that name it: every page of docs/PAGES in the
    nav, and every verb's page among them."""
    paths = [path for path in nav_files(nav) if path.startswith(PAGES)]
    on_disk = {p.relative_to(DOCS).as_posix() for p in (DOCS / PAGES).glob("*.md")}
    if unlisted := sorted(on_disk - set(paths)):
        raise RuntimeError(f"pages of verbs missing from mkdocs.yml's nav: {unlisted}")
    by_page: dict[str, list[Entry]] = {}
    for entry in entries():
        by_page.setdefault(f"{PAGES}{page_of(entry)}.md", []).append(entry)
    if lost := sorted(f"vtp {e.name} ({path})" for path, es in by_page.items() if path not in paths for e in es):
        raise RuntimeError(f"verbs whose page (VERBS in vtp/cli/verbs.py) is not a page of the nav under "
                           f"docs/{PAGES}: {lost}")
    return [Page(path, by_page.get(path, [])) for path in paths]


def collect(verbs: list[str]) -> dict[str, str]:
    """Each verb's `--help`, as `vtp VERB --help` prints it at COLUMNS."""
    env = {**os.environ, "COLUMNS": COLUMNS, "NO_COLOR": "1", "PYTHONWARNINGS": "ignore"}
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "help.json"
        proc = subprocess.run([sys.executable, "-c", CHILD, str(result), json.dumps(verbs)],
                              cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        if proc.returncode or not result.is_file():
            raise RuntimeError(f"collecting `vtp VERB --help` failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
        helps = json.loads(result.read_text())
    failed = [v for v in verbs if helps[v]["code"] != 0]
    if failed:
        details = " | ".join(helps[v]["text"][-500:] for v in failed)
        raise RuntimeError(f"`vtp VERB --help` failed for {failed}: {details}")
    return {verb: plain(helps[verb]["text"]) for verb in verbs}


def plain(text: str) -> str:
    """Help text as code shows it: Sphinx roles as the name they stand for (``~`` keeps the last part, as
    Sphinx does), reST literals without their backticks, no trailing blanks."""
    text = ROLE.sub(lambda m: m[2].rsplit(".", 1)[-1] if m[1] else m[2], text)
    text = LITERAL.sub(r"\1", text)
    return "\n".join(line.rstrip() for line in text.strip("\n").splitlines())


def anchor(verb: str) -> str:
    return "vtp-" + verb.replace(" ", "-")


def code_block(command: str, text: str, indent: str = "") -> list[str]:
    lines = ["```text", f"$ {command} --help", *text.splitlines(), "```"]
    return [indent + line if line else "" for line in lines]


def verb_sections(page: Page, helps: dict[str, str]) -> str:
    """A page's generated part: a section per verb with its help, folded for Lightning's verbs."""
    out = [""]
    for entry in page.entries:
        verb, command = entry.name, f"vtp {entry.name}"
        out += [f"## `{command}` {{#{anchor(verb)}}}", ""]
        if entry.verb.lightning:
            out += [f'??? note "Full `{command} --help`"', "", *code_block(command, helps[verb], "    "), ""]
        else:
            out += [*code_block(command, helps[verb]), ""]
    return "\n".join(out)


def overview(pages: list[Page], helps: dict[str, str]) -> str:
    """The overview's generated part: the pages of verbs, and `vtp --help`, which lists the commands."""
    out = ["", "## The pages", "", "| page | what for | verbs |", "| --- | --- | --- |"]
    for page in pages:
        link = Path(page.path).relative_to(Path(OVERVIEW).parent).as_posix()
        verbs = ", ".join(f"[`vtp {verb}`]({link}#{anchor(verb)})" for verb in page.verbs)
        out.append(f"| [{page.title}]({link}) | {page.description} | {verbs} |")
    out += ["", "## `vtp --help` {#vtp}", "", *code_block("vtp", helps[""]), ""]
    return "\n".join(out)


def generated(nav: list) -> dict[str, str]:
    """What is appended to each page: page path -> markdown."""
    pages = verb_pages(nav)
    helps = collect(["", *(verb for page in pages for verb in page.verbs)])
    return {OVERVIEW: overview(pages, helps), **{page.path: verb_sections(page, helps) for page in pages}}


if __name__ == "<run_path>":  # mkdocs-gen-files runs the script with runpy.run_path
    import mkdocs_gen_files

    for path, text in generated(mkdocs_gen_files.config.nav).items():
        with mkdocs_gen_files.open(path, "a") as fh:  # after the page's own text
            fh.write(text)
elif __name__ == "__main__":  # by hand: python docs/gen_cli_reference.py > /tmp/cli.md (each page's part)
    from mkdocs.config import load_config

    for path, text in generated(load_config(str(ROOT / "mkdocs.yml")).nav).items():
        sys.stdout.write(f"<!-- docs/{path} -->\n{text}\n")
