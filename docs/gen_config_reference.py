"""Build the config-key reference (reference/configs.md) from the code, when the site is built.

Run by mkdocs-gen-files (mkdocs.yml). Nothing here is copied by hand: the keys, types and defaults come from
the classes the yaml files name (their ``__init__`` signature and its ``Args:`` docstring) and from the
config dataclasses (their fields and the comments beside them); the sweep format is the module docstring of
``vtp.study.definition``. A key added to the code shows up here at the next build.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import io
import re
import sys
import textwrap
import tokenize
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PAGE = "reference/configs.md"
EDIT = "docs/gen_config_reference.py"


def cell(text: str) -> str:
    """One markdown table cell: no newlines, pipes escaped, and outside `code` brackets escaped (a comment's
    "[--option VALUE] [--other]" is no markdown link)."""
    parts = " ".join(str(text).split()).split("`")  # odd parts are code spans, where a pipe splits no cell
    return "`".join(p if i % 2 else p.replace("|", "\\|").replace("[", "\\[").replace("]", "\\]")
                    for i, p in enumerate(parts))


def code(value) -> str:
    """Inline code in a table cell, on one line (Python-Markdown's tables split no cell at a pipe in code)."""
    return "`" + " ".join(str(value).split()).replace("`", "'") + "`"


def key_cell(key: str) -> str:
    """A config key as its table cell: code that the browser never breaks, so a key reads whole in its column
    (attr_list puts the style on the code element)."""
    return f'`{key}`{{: style="white-space: nowrap" }}'


def yaml_value(value) -> str:
    if dataclasses.is_dataclass(value):
        return "(section)"
    if isinstance(value, tuple):
        value = list(value)
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    return text.removesuffix("\n...").removesuffix("...").strip()


# -- docstrings ------------------------------------------------------------------------------------------------

def args_section(doc: str | None) -> dict[str, str]:
    """``name: text`` entries of a Google-style ``Args:`` section."""
    if not doc:
        return {}
    lines = inspect.cleandoc(doc).splitlines()
    out, name, in_args, indent = {}, None, False, None
    for line in lines:
        if re.match(r"^(Args|Arguments|Parameters|Attributes):\s*$", line.strip()) and not line.startswith(" " * 8):
            in_args, indent = True, None
            continue
        if not in_args:
            continue
        if line.strip() == "":
            continue
        this = len(line) - len(line.lstrip())
        if indent is None:
            indent = this
        if this < indent:  # the section ended
            break
        m = re.match(r"^(\*{0,2}\w+)(\s*\([^)]*\))?:\s*(.*)$", line.strip())
        if this == indent and m:
            name = m.group(1)
            out[name] = m.group(3)
        elif name:
            out[name] += " " + line.strip()
    return out


def summary(doc: str | None) -> str:
    """A docstring's text before its first section (Args:, Returns:, ...)."""
    if not doc:
        return ""
    text = inspect.cleandoc(doc)
    return re.split(r"\n\s*(Args|Arguments|Parameters|Returns|Raises|Yields|Example|Examples):\s*\n", text)[0].strip()


def rst_to_markdown(text: str) -> str:
    """Turn reST literal blocks (a paragraph ending in ``::`` and an indented block) into fenced code."""
    out, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        line = lines[i]
        if line.rstrip().endswith("::"):
            out.append(line.rstrip()[:-1] if not line.rstrip().endswith(" ::") else line.rstrip()[:-3])
            i += 1
            block = []
            while i < len(lines) and (lines[i].strip() == "" or lines[i].startswith(" ")):
                block.append(lines[i])
                i += 1
            while block and not block[-1].strip():
                block.pop()
            out += ["", "```yaml", textwrap.dedent("\n".join(block)).strip("\n"), "```", ""]
            continue
        out.append(line)
        i += 1
    return "\n".join(out)


# -- classes named by the model configs --------------------------------------------------------------------------

def import_object(path: str):
    module, _, name = path.rpartition(".")
    return getattr(importlib.import_module(module), name)


def class_paths(node, found: list[str]) -> list[str]:
    if isinstance(node, dict):
        if isinstance(node.get("class_path"), str) and node["class_path"] not in found:
            found.append(node["class_path"])
        for value in node.values():
            class_paths(value, found)
    elif isinstance(node, list):
        for value in node:
            class_paths(value, found)
    return found


def where_used(model_configs: dict[str, dict]) -> dict[str, str]:
    """class_path -> the dotted key it is configured under (model, data, trainer.callbacks, ...)."""
    keys = {}
    for cfg in model_configs.values():
        for top, value in cfg.items():
            if isinstance(value, dict) and "class_path" in value:
                keys.setdefault(value["class_path"], top)
            if isinstance(value, dict):
                for sub, inner in value.items():
                    for path in class_paths(inner, []):
                        keys.setdefault(path, f"{top}.{sub}")
    return keys


LINKED = {"data"}  # init arguments that LightningCLI links from the data module (vtp.training.lightning_cli)


def signature_table(cls, prefix: str) -> list[str]:
    init = cls.__init__
    docs = {**args_section(cls.__doc__), **args_section(init.__doc__)}
    rows = ["| key | type | default | what it does |", "| --- | --- | --- | --- |"]
    for name, param in inspect.signature(init).parameters.items():
        if name == "self" or name in LINKED or param.kind in (param.VAR_POSITIONAL, param.VAR_KEYWORD):
            continue
        annotation = "" if param.annotation is param.empty else param.annotation
        annotation = annotation if isinstance(annotation, str) else inspect.formatannotation(annotation)
        default = "required" if param.default is param.empty else code(yaml_value(param.default))
        rows.append(f"| {key_cell(prefix + name)} | {code(annotation) if annotation else ''} | {default} | "
                    f"{cell(docs.get(name, ''))} |")
        if dataclasses.is_dataclass(param.default):  # a section of its own (the network's config): its fields
            rows += section_rows(param.default, f"{prefix}{name}.")
    return rows


def section_rows(value, prefix: str) -> list[str]:
    """The rows of a dataclass-typed argument's fields (and of the dataclasses within it), keyed under it."""
    cls = type(value)
    docs = args_section(cls.__doc__)
    rows = []
    for f in dataclasses.fields(cls):
        default = getattr(value, f.name)
        annotation = f.type if isinstance(f.type, str) else inspect.formatannotation(f.type)
        rows.append(f"| {key_cell(prefix + f.name)} | {code(annotation)} | {code(yaml_value(default))} | "
                    f"{cell(docs.get(f.name, ''))} |")
        if dataclasses.is_dataclass(default):
            rows += section_rows(default, f"{prefix}{f.name}.")
    return rows


def model_section() -> list[str]:
    files = sorted((ROOT / "configs").glob("*.yaml"))
    configs = {f.name: yaml.safe_load(f.read_text()) for f in files}
    out = ["## Model configs: `configs/*.yaml`", "",
           "LightningCLI files for `vtp fit`, `validate`, `test` and `predict` (`--config FILE`; any key can be given "
           "on the command line as `--model.init_args.KEY VALUE`, and `vtp fit --config FILE --print_config` prints "
           "the whole resolved config). Each file's opening comment:", "",
           "| file | what it is |", "| --- | --- |"]
    for f in files:
        out.append(f"| `configs/{f.name}` | {opening_comment(f)} |")
    out += ["", "The top-level keys are LightningCLI's: `seed_everything`, `model`, `data`, `trainer` (every "
            "[`lightning.pytorch.Trainer`](https://lightning.ai/docs/pytorch/stable/common/trainer.html) argument), "
            "and vtp's own `checkpoint.*`, `rollouts.*` (the open-loop rollouts of every test: "
            "[metrics](../concepts/metrics.md#open-loop-rollouts-k-steps-ahead)), `test_after_fit` and `predictions` "
            "(see [`vtp fit --help`](commands/training.md#vtp-fit)). "
            "The vtp classes the files name, with the keys of their `init_args`:", ""]
    used = where_used(configs)
    for path in class_paths(list(configs.values()), []):
        if not path.startswith("vtp."):
            continue
        cls = import_object(path)
        key = used.get(path, "")
        prefix = f"{key}.init_args." if key in ("model", "data") else ""
        out += [f"### `{path}`", "", f"Configured under `{key}`." if key else "", "", summary(cls.__doc__), ""]
        out += signature_table(cls, prefix) + [""]
    others = [p for p in class_paths(list(configs.values()), []) if not p.startswith("vtp.")]
    out += ["The other classes the files name are Lightning's own: " + ", ".join(f"`{p}`" for p in others) + ".", ""]
    return out


# -- dataclass configs (configs/data, configs/control) ----------------------------------------------------------

def field_comments(cls) -> dict[str, str]:
    """field name -> the comment block above it and the comment on its own lines, from the class's source."""
    source = textwrap.dedent(inspect.getsource(cls))
    lines = source.splitlines()
    comments: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    out = {}
    body = ast.parse(source).body[0].body
    for node in body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        above, n = [], node.lineno - 1
        while n >= 1 and lines[n - 1].strip().startswith("#"):
            above.insert(0, comments.get(n, ""))
            n -= 1
        inline = [comments[k] for k in range(node.lineno, node.end_lineno + 1) if k in comments]
        text = " ".join(above + inline)
        out[node.target.id] = re.sub(r"\s*(noqa|type: ignore)\b.*$", "", text)
    return out


def class_doc(klass) -> str:
    """A class's own docstring; "" for a dataclass without one (its generated signature is no description)."""
    doc = inspect.getdoc(klass) or ""
    return "" if doc.startswith(klass.__name__ + "(") else doc


def limits(f: dataclasses.Field) -> str:
    words = {"min": ">=", "gt": ">", "max": "<="}
    return ", ".join(f"{words.get(k, k)} {v}" for k, v in f.metadata.items())


def dataclass_rows(cls, prefix: str, rows: list[str], sections: list[tuple[str, type]]) -> None:
    comments = field_comments(cls)
    hints = {f.name: f.type for f in dataclasses.fields(cls)}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(default):
            sections.append((key, type(default)))
            first = class_doc(type(default)).split("\n\n")[0]
            rows.append(f"| {key_cell(key)} | section | | {cell(first)} [below](#{anchor(key)}) |")
            continue
        doc = comments.get(f.name, "")
        bound = limits(f)
        if bound:
            doc = f"{doc} ({bound})" if doc else f"({bound})"
        rows.append(f"| {key_cell(key)} | {code(hints[f.name])} | {code(yaml_value(default))} | {cell(doc)} |")


def anchor(key: str) -> str:
    return "key-" + key.replace(".", "-").replace("_", "-")


def dataclass_section(cls, title_prefix: str = "") -> list[str]:
    out, queue = [], [("", cls)]
    while queue:
        prefix, klass = queue.pop(0)
        rows = ["| key | type | default | what it does |", "| --- | --- | --- | --- |"]
        sections: list[tuple[str, type]] = []
        dataclass_rows(klass, f"{prefix}." if prefix else "", rows, sections)
        name = f"`{prefix}`" if prefix else "top level"
        heading = f"#### {title_prefix}{name}" + (f" {{#{anchor(prefix)}}}" if prefix else "")
        doc = class_doc(klass)
        out += [heading, "", f"`{klass.__module__}.{klass.__name__}`", "", doc, "", *rows, ""]
        queue = sections + queue
    return out


def opening_comment(path: Path) -> str:
    """A yaml file's opening comment as one table cell: its indented lines (commands) as code."""
    parts = []
    for line in path.read_text().splitlines():
        if not line.startswith("#"):
            break
        text = line[1:]
        # a command
        if text.strip().startswith(("vtp ", "make ", "python ")) or text.startswith("   ") and text.strip():
            parts.append(code(text.strip()))
        else:
            parts.append(cell(text.strip()))
    return " ".join(p for p in parts if p)


def yaml_files_table(folder: str) -> list[str]:
    rows = ["| file | what it is |", "| --- | --- |"]
    for f in sorted((ROOT / folder).glob("*.yaml")):
        rows.append(f"| `{folder}/{f.name}` | {opening_comment(f)} |")
    return rows


def data_section() -> list[str]:
    from vtp.data.config import DataConfig

    return ["## Data configs: `configs/data/*.yaml`", "",
            "Read by `vtp data --config FILE` (and named as `scene:` by the control configs). Loaded strictly: an "
            "unknown key or an out-of-range value ends the command with one line naming the key and the file. A "
            "file sets only what differs from the defaults below; `--episodes`, `--steps`, `--workers` and `--seed` "
            "override the file.", "", *yaml_files_table("configs/data"), "",
            "### Keys", "", *dataclass_section(DataConfig)]


def control_section() -> list[str]:
    from vtp.control.config import ControlConfig

    return ["## Control configs: `configs/control/*.yaml`", "",
            "Read by `vtp control --task NAME` (a name under `configs/control/` or a yaml path). Loaded strictly, as "
            "the data configs; the top-level keys can also be given on the command line (`vtp control --help`).", "",
            *yaml_files_table("configs/control"), "", "### Keys", "", *dataclass_section(ControlConfig)]


def sweep_section() -> list[str]:
    definition = importlib.import_module("vtp.study.definition")
    return ["## Sweep definitions: `sweeps/*.yaml`", "", "Read by `vtp sweep --config FILE`.", "",
            *yaml_files_table("sweeps"), "", "### Format", "",
            f"From the docstring of `{definition.__name__}`:", "", rst_to_markdown(inspect.getdoc(definition)), ""]


def page() -> str:
    out = ["# Config files", "",
           "Generated from the code when the site is built (`docs/gen_config_reference.py`): the keys, types and "
           "defaults are the code's, and the descriptions are the docstrings and comments beside them.", "",
           "- [Model configs](#model-configs-configsyaml): LightningCLI files for `vtp fit` and friends",
           "- [Data configs](#data-configs-configsdatayaml): the scene and the dataset `vtp data` writes",
           "- [Control configs](#control-configs-configscontrolyaml): the tasks, controllers and planner budgets of "
           "`vtp control`",
           "- [Sweep definitions](#sweep-definitions-sweepsyaml): Optuna studies for `vtp sweep`", ""]
    out += model_section() + data_section() + control_section() + sweep_section()
    return "\n".join(out) + "\n"


if __name__ == "<run_path>":  # mkdocs-gen-files runs the script with runpy.run_path
    import mkdocs_gen_files

    with mkdocs_gen_files.open(PAGE, "w") as fh:
        fh.write(page())
    mkdocs_gen_files.set_edit_path(PAGE, EDIT)
elif __name__ == "__main__":  # by hand: python docs/gen_config_reference.py > /tmp/configs.md
    sys.stdout.write(page())
