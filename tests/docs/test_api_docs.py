"""The Python API reference (docs/reference/api.md) and the config reference (docs/gen_config_reference.py).

Public: each name in the ``__all__`` of a vtp package or module, the objects api.md renders beyond those, and the
public methods and properties of each public class. Every one is in api.md and has a docstring without Sphinx
roles (mkdocstrings prints ``:class:`X``` as written). Every config key the generator lists has a description
that says more than its bound. The code is read as mkdocstrings reads it: statically, with griffe.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
from collections.abc import Iterator

import pytest

from conftest import REPO, missing_in_ci

API_PAGE = REPO / "docs" / "reference" / "api.md"
CONFIG_GENERATOR = REPO / "docs" / "gen_config_reference.py"
SPHINX_ROLE = re.compile(r":(?:py:)?(?:class|meth|func|attr|mod|obj|exc|data|const|ref|term|doc):`")
CELL = re.compile(r"(?<!\\)\|")  # a table's cell border: a pipe not escaped
SECTION_LINK = re.compile(r"\s*\[below\]\(#[^)]*\)$")  # a section's row ends in a link to its table
BOUND = re.compile(r"\s*\((?:>=|>|<=) [^()]*\)$")


@pytest.fixture(scope="module")
def griffe():
    try:
        return importlib.import_module("griffe")
    except ImportError:
        missing_in_ci("griffe (the docs extra: pip install -e '.[docs]')")


@pytest.fixture(scope="module")
def package(griffe):
    loader = griffe.GriffeLoader(search_paths=[str(REPO)], docstring_parser=griffe.Parser.google)
    vtp = loader.load("vtp")
    loader.resolve_aliases(implicit=False, external=False)
    return vtp


def rendered() -> list[str]:
    """The objects api.md renders, by their ``::: path`` lines."""
    return re.findall(r"^::: (\S+)", API_PAGE.read_text(), flags=re.M)


def modules(module) -> Iterator:
    yield module
    for sub in module.modules.values():
        yield from modules(sub)


def canonical(module, name: str):
    """The object ``module.name`` stands for: its definition, where the name is imported from elsewhere or
    made on first use by the module's ``__getattr__`` (``vtp.Predictor``)."""
    if name in module.members:
        member = module.members[name]
        return member.final_target if member.is_alias else member
    runtime = getattr(importlib.import_module(module.path), name)
    return module.package[f"{runtime.__module__}.{runtime.__qualname__}".removeprefix("vtp.")]


def public(package) -> dict[str, tuple[object, set[str]]]:
    """Each public object by the path of its definition, with the paths it is public under: the names of every
    ``__all__``, the objects api.md renders, and their classes' public methods and properties."""
    found: dict[str, tuple[object, set[str]]] = {}

    def add(obj, name: str) -> None:
        found.setdefault(obj.path, (obj, set()))[1].update({name, obj.path})

    for module in modules(package):
        for name in module.exports or ():
            add(canonical(module, name), f"{module.path}.{name}")
    for path in rendered():
        obj = package if path == "vtp" else package[path.removeprefix("vtp.")]
        add(obj.final_target if obj.is_alias else obj, path)
    for obj, names in list(found.values()):
        if obj.is_class:
            for name, member in obj.members.items():
                if not name.startswith("_") and not member.is_alias and (
                        member.is_function or "property" in member.labels):
                    for parent in names:
                        add(member, f"{parent}.{name}")
    return found


def test_every_public_name_is_in_the_reference(package):
    shown = set(rendered())
    missing = [path for path, (_, names) in public(package).items()
               if not any(name in shown or name.rpartition(".")[0] in shown for name in names)]
    assert not missing, f"not in {API_PAGE.name} (add a `::: path` block): {missing}"


def test_every_public_name_has_a_docstring(package):
    lacking = [path for path, (obj, _) in public(package).items()
               if not (obj.docstring and obj.docstring.value.strip())]
    assert not lacking, f"public names without a docstring: {lacking}"


def test_no_docstring_holds_a_sphinx_role(package):
    objects = [obj for obj, _ in public(package).values()]
    modules_shown = {obj.parent for obj in objects if obj.parent is not None and obj.parent.is_module}
    roles = [f"{obj.path}: {match}" for obj in [*objects, *modules_shown] if obj.docstring
             for match in SPHINX_ROLE.findall(obj.docstring.value)]
    assert not roles, f"Sphinx roles, which mkdocstrings prints raw (write [`X`][vtp.module.X] or `X`): {roles}"


def sections(*objects) -> dict[str, list]:
    """kind (parameters, attributes, returns, ...) -> the entries of those sections of the objects' docstrings."""
    out: dict[str, list] = {}
    for obj in objects:
        for section in obj.docstring.parsed if obj is not None and obj.docstring else ():
            out.setdefault(section.kind.value, []).extend(section.value if isinstance(section.value, list) else
                                                          [section.value])
    return out


def undocumented(obj) -> list[str]:
    """What the Google-style docstring of a function, or of a class and its ``__init__``, leaves out: an argument
    without an ``Args:`` entry (a dataclass's field may be an ``Attributes:`` entry instead), or a function's
    ``Returns:`` where it returns something."""
    init = obj.members.get("__init__") if obj.is_class else obj
    if init is not None and init.is_alias:
        init = None
    found = sections(obj, init) if obj.is_class else sections(obj)
    named = {entry.name.lstrip("*") for kind in ("parameters", "other parameters", "attributes")
             for entry in found.get(kind, [])}
    params = [p.name for p in (init.parameters if init is not None else ()) if p.name not in ("self", "cls")]
    missing = [f"Args: {name}" for name in params if name not in named]
    returns = obj.is_function and obj.returns is not None and str(obj.returns) != "None"
    if returns and "property" not in obj.labels and not ({"returns", "yields"} & set(found)):
        missing.append("Returns:")
    arity = len(obj.returns.slice.elements) if returns and str(obj.returns).startswith("tuple[") and hasattr(
        obj.returns.slice, "elements") else 1
    if len(found.get("returns", [])) > arity:  # a description's next line not indented: griffe reads a new item
        missing.append("Returns: one item per value (indent a description's further lines)")
    missing += [f"Raises: {entry.annotation} is no exception's name" for entry in found.get("raises", [])
                if not re.fullmatch(r"[A-Z]\w*", str(entry.annotation))]
    return missing


def test_public_docstrings_say_arguments_and_returns(package):
    lacking = {path: gaps for path, (obj, _) in public(package).items()
               if (obj.is_function or obj.is_class) and (gaps := undocumented(obj))}
    assert not lacking, f"Google-style sections missing: {lacking}"


def config_rows() -> list[tuple[str, str]]:
    """(key, description) of every key of the config reference, as the site's build generates it."""
    spec = importlib.util.spec_from_file_location("gen_config_reference", CONFIG_GENERATOR)
    generator = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(generator)
    rows = []
    for line in generator.page().splitlines():
        cells = [cell.strip() for cell in CELL.split(line)[1:-1]]
        if len(cells) == 4 and cells[0].startswith("`"):  # | `key` | type | default | description |
            rows.append((cells[0].split("`")[1], SECTION_LINK.sub("", cells[3])))
    return rows


def test_every_config_key_has_a_description():
    rows = config_rows()
    assert len(rows) > 100, f"the config reference lists only {len(rows)} keys: has its table changed?"
    bare = [key for key, doc in rows if not BOUND.sub("", doc).strip()]
    assert not bare, f"config keys with no description beyond a bound (a comment beside the field): {bare}"
