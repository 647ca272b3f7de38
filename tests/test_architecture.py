"""docs/architecture.md held true: its layer table, its import order and its table of words.

- every module of the package stands in exactly one row of the layer table;
- no import, lazy ones and ``if TYPE_CHECKING:`` ones included, goes from a layer to one listed
  after it (a module imports from its own layer and the layers before it);
- the table "Where a kind's words still stand" lists, for each pattern, the files it is found in.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "virtualarm_pin"
PAGE = (ROOT / "docs" / "architecture.md").read_text()


def section(title: str) -> str:
    """The text of the page's section ``## title``, to the next ``## ``."""
    start = PAGE.index(f"## {title}\n")
    end = PAGE.find("\n## ", start + 1)
    return PAGE[start : end if end > 0 else len(PAGE)]


def table_rows(text: str) -> list[list[str]]:
    """The cells of a Markdown table's body rows."""
    rows = [line for line in text.splitlines() if line.startswith("|")]
    return [[cell.strip() for cell in re.split(r"(?<!\\)\|", row.strip("|"))] for row in rows[2:]]


def layers() -> list[list[str]]:
    """Per row of the layer table, its places (``checks.py``, ``model/``), relative to the package."""
    return [re.findall(r"`([^`]+)`", row[0]) for row in table_rows(section("Layers"))]


def modules() -> dict[str, Path]:
    """Every module of the package by its dotted name."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = path
    return out


def layer_of(module: str, rows: list[list[str]]) -> list[int]:
    """The rows whose places hold ``module`` (a file, or a folder it is in)."""
    relative = module.removeprefix("virtualarm_pin").lstrip(".").replace(".", "/")
    found = []
    for index, places in enumerate(rows):
        for place in places:
            if (place.endswith("/") and (relative + "/").startswith(place)) or place == f"{relative}.py":
                found.append(index)
    return found


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The package's modules ``name`` imports: at the top, inside functions, under TYPE_CHECKING."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            found |= {base} | {f"{base}.{a.name}" for a in node.names}
    out = set()
    for target in found:
        while target and target not in known:
            target = target.rsplit(".", 1)[0] if "." in target else ""
        if target and target != name and not (path.name == "__init__.py" and target.startswith(name + ".")):
            out.add(target)
    return out


def test_every_module_stands_in_one_layer():
    rows = layers()
    placed = {name: layer_of(name, rows) for name in modules() if name != "virtualarm_pin"}
    assert {name: where for name, where in placed.items() if len(where) != 1} == {}


def test_no_import_goes_against_the_layer_order():
    rows, found = layers(), modules()
    known = set(found)
    against = []
    for name, path in found.items():
        if name == "virtualarm_pin":  # the package's face re-exports from every layer
            continue
        (mine,) = layer_of(name, rows)
        for target in imports(name, path, known):
            if target == "virtualarm_pin":
                against.append(f"{name} -> virtualarm_pin (import the module itself)")
            elif layer_of(target, rows)[0] > mine:
                against.append(f"{name} -> {target}")
    assert against == []


WORDS = table_rows(section("Where a kind's words still stand"))


@pytest.mark.parametrize("row", WORDS, ids=[row[0] for row in WORDS])
def test_the_table_of_words_is_what_grep_finds(row):
    pattern = re.compile(re.findall(r"`([^`]+)`", row[0])[0].replace("\\|", "|"))
    count, listed = int(row[1]), set(re.findall(r"`([^`]+\.(?:py|hpp|cpp))`", row[2]))
    files = sorted(p for p in PACKAGE.rglob("*") if p.suffix in (".py", ".hpp", ".cpp"))
    found = {str(p.relative_to(PACKAGE)) for p in files if pattern.search(p.read_text())}
    assert (len(found), found) == (count, listed)
