"""The layout's rules (docs/ARCHITECTURE.md) as a contract over the source.

The rooms table in docs/ARCHITECTURE.md is the rule book: which project rooms and which
third-party packages each room may import. `check_tree` reads every import of every
module (module level and inside functions: a lazy import is still a dependency) and
names each breach; the real tree must have none, and trees with a planted breach of each
kind must be caught.
"""

from __future__ import annotations

import ast
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "ARCHITECTURE.md"
NOT_ROOMS = {"tests", "docs", "build", "out"}  # top-level folders that hold no library code
ARGPARSE_ROOM = "cli"


@dataclass(frozen=True)
class Room:
    name: str
    order: int  # row in the table: a room may import only rooms of smaller order
    project: frozenset[str]
    third_party: frozenset[str]


def _cell_names(cell: str) -> frozenset[str]:
    cell = cell.strip()
    if cell in {"-", ""}:
        return frozenset()
    return frozenset(x.strip().strip("`").rstrip("/") for x in cell.split(","))


def parse_rooms(text: str) -> dict[str, Room]:
    m = re.search(r"<!-- rooms:begin -->\n(.*?)<!-- rooms:end -->", text, re.S)
    assert m, "docs/ARCHITECTURE.md has no <!-- rooms:begin --> ... <!-- rooms:end --> table"
    rows = [line for line in m.group(1).splitlines() if line.startswith("| `")]
    rooms: dict[str, Room] = {}
    for i, line in enumerate(rows):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        assert len(cells) == 4, f"rooms table row needs 4 cells: {line}"
        name = cells[0].strip("`").rstrip("/")
        rooms[name] = Room(name, i, _cell_names(cells[2]), _cell_names(cells[3]))
    return rooms


def _module_name(root: Path, path: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(tree: ast.AST, module: str, is_package: bool) -> list[tuple[int, str, list[str]]]:
    """(line, absolute dotted name, names taken from it) of every import in a module;
    `import a.b` gives ("a.b", []), `from a import b, c` gives ("a", ["b", "c"])."""
    out: list[tuple[int, str, list[str]]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            out.append((node.lineno, base, [a.name for a in node.names]))
    return out


def top_packages(root: Path) -> set[str]:
    return {
        p.parent.name for p in root.glob("*/__init__.py") if p.parent.name not in NOT_ROOMS
    }


def check_tree(root: Path, rooms: dict[str, Room]) -> list[str]:
    """Every breach of the rules in the tree at `root`, one line each (empty: none)."""
    errors: list[str] = []
    for name, room in rooms.items():
        for dep in room.project:
            if dep not in rooms:
                errors.append(f"table: `{name}` may import `{dep}`, which has no row")
            elif rooms[dep].order >= room.order:
                errors.append(f"table: `{name}` may import `{dep}`, listed below it (the table must be a layering)")
    packages = top_packages(root)
    for pkg in sorted(packages - set(rooms)):
        errors.append(f"{pkg}/: a package with no row in docs/ARCHITECTURE.md")
    for name in sorted(set(rooms) - packages):
        errors.append(f"table: room `{name}` has no package {name}/__init__.py")
    modules: dict[str, Path] = {}
    for pkg in packages:
        for path in (root / pkg).rglob("*.py"):
            modules[_module_name(root, path)] = path
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in sorted(modules.items()):
        rel = path.relative_to(root)
        own = mod.split(".")[0]
        room = rooms.get(own)
        for line, base, names in _imports(ast.parse(path.read_text(encoding="utf-8")), mod, path.name == "__init__.py"):
            top = base.split(".")[0]
            if top == "argparse" and own != ARGPARSE_ROOM:
                errors.append(f"{rel}:{line}: imports argparse (only {ARGPARSE_ROOM}/ may)")
            # `from pkg import mod` depends on pkg.mod; `from mod import NAME` on mod
            wanted = [f"{base}.{n}" if f"{base}.{n}" in modules else base for n in names] or [base]
            for name in dict.fromkeys(wanted):
                target = name
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target:
                    if target != mod:
                        graph[mod].add(target)
                    if room is not None and top != own and top not in room.project:
                        errors.append(f"{rel}:{line}: `{own}` imports `{name}` (`{own}` may import: "
                                      f"{', '.join(sorted(room.project)) or 'no project room'})")
                elif top in packages:
                    continue  # a project package's name that is not a module
                elif top not in sys.stdlib_module_names and room is not None and top not in room.third_party:
                    errors.append(f"{rel}:{line}: `{own}` imports third-party `{top}` (`{own}` may import: "
                                  f"{', '.join(sorted(room.third_party)) or 'the standard library only'})")
    errors += [f"import cycle: {' -> '.join(c)}" for c in _cycles(graph)]
    return errors


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through each strongly connected component of more than one module
    (Tarjan, iterative), or a module that imports itself."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            nxt = next(it, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                elif nxt in on_stack:
                    low[v] = min(low[v], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(_one_cycle(graph, set(comp)))
    return found


def _one_cycle(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """A shortest cycle through the component's first module (breadth first)."""
    first = min(comp)
    prev: dict[str, str] = {}
    frontier = [first]
    while frontier:
        nxt_frontier = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == first:
                    path = [v]
                    while path[-1] != first:
                        path.append(prev[path[-1]])
                    return [*reversed(path), first]
                if w not in prev:
                    prev[w] = v
                    nxt_frontier.append(w)
        frontier = nxt_frontier
    return sorted(comp)  # unreachable for a strongly connected component


RULES = parse_rooms(DOC.read_text(encoding="utf-8"))


def test_the_tree_keeps_every_rule() -> None:
    assert check_tree(ROOT, RULES) == []


def test_every_room_is_on_the_map_and_the_map_is_a_layering() -> None:
    assert set(RULES) == top_packages(ROOT)
    # the rules the issue set, read from the table
    assert RULES["protocol"].project == {"common"}
    assert RULES["protocol"].third_party <= {"numpy", "cantools"}
    assert RULES["firmware_model"].project == set() and RULES["firmware_model"].third_party == set()
    assert not RULES["sim"].project & {"hil", "firmware", "cli", "protocol", "verify", "studies", "logtools"}
    assert all("cli" not in r.project for n, r in RULES.items() if n != "cli")
    # the ROS node builds on the bridge and the simulator; nothing but the CLI imports it
    assert RULES["rosnode"].project <= {"common", "protocol", "sim", "hil"}
    assert all("rosnode" not in r.project for n, r in RULES.items() if n != "cli")


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of the project's packages, to plant breaches in."""
    for pkg in top_packages(ROOT):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.c", "*.h", "port"))
    assert check_tree(tmp_path, RULES) == []
    return tmp_path


def _plant(tree: Path, rel: str, code: str) -> None:
    p = tree / rel
    p.write_text(p.read_text(encoding="utf-8") + "\n" + code + "\n", encoding="utf-8")


def test_catches_the_protocol_reaching_into_the_simulator(tree: Path) -> None:
    _plant(tree, "protocol/codec.py", "def _f():\n    from sim.scenario import load_scenario\n    return load_scenario")
    errs = check_tree(tree, RULES)
    assert len(errs) == 1 and "protocol/codec.py" in errs[0] and "`protocol` imports `sim.scenario`" in errs[0], errs


def test_catches_a_third_party_import_in_the_twin(tree: Path) -> None:
    _plant(tree, "firmware_model/qmath.py", "import numpy as np")
    errs = check_tree(tree, RULES)
    assert errs == [f"firmware_model/qmath.py:{len((tree / 'firmware_model/qmath.py').read_text().splitlines())}: "
                    "`firmware_model` imports third-party `numpy` (`firmware_model` may import: the standard library only)"]


def test_catches_argparse_outside_the_cli(tree: Path) -> None:
    _plant(tree, "sim/plant.py", "import argparse")
    errs = check_tree(tree, RULES)
    assert len(errs) == 1 and errs[0].startswith("sim/plant.py:") and "imports argparse (only cli/ may)" in errs[0], errs


def test_catches_the_simulator_importing_the_bus_side(tree: Path) -> None:
    _plant(tree, "sim/plots.py", "from hil.bus import open_bus")
    errs = check_tree(tree, RULES)
    assert any("`sim` imports `hil.bus" in e for e in errs), errs


def test_catches_an_import_cycle_inside_a_room(tree: Path) -> None:
    # hil.runlog is imported by hil.runner; the planted import closes a loop
    _plant(tree, "hil/runlog.py", "def _f():\n    import hil.runner\n    return hil.runner")
    errs = check_tree(tree, RULES)
    assert len(errs) == 1 and errs[0].startswith("import cycle: ") and "hil.runlog" in errs[0] and "hil.runner" in errs[0], errs


def test_catches_a_package_missing_from_the_map(tree: Path) -> None:
    (tree / "gadgets").mkdir()
    (tree / "gadgets" / "__init__.py").write_text("")
    assert check_tree(tree, RULES) == ["gadgets/: a package with no row in docs/ARCHITECTURE.md"]


def test_catches_a_table_that_is_not_a_layering() -> None:
    bad = dict(RULES)
    bad["common"] = Room("common", 0, frozenset({"protocol"}), frozenset())
    errs = [e for e in check_tree(ROOT, bad) if e.startswith("table:")]
    assert errs == ["table: `common` may import `protocol`, listed below it (the table must be a layering)"]


def test_the_readme_layout_lists_every_room() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = text.split("## Layout", 1)[1].split("```", 2)[1]
    listed = {line.split("/", 1)[0] for line in block.splitlines() if re.match(r"^[a-z_]+/ ", line)}
    assert set(RULES) <= listed, sorted(set(RULES) - listed)


def test_every_room_is_installed() -> None:
    """pyproject's package list names every room: a room left out imports from a checkout's
    root (where the tests run) but not from the installed `ddmr` (conformance/ was missing:
    `ddmr conformance` failed with ModuleNotFoundError outside the checkout's directory)."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    include = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    listed = {p.rstrip("*") for p in include}
    assert top_packages(root) <= listed, sorted(top_packages(root) - listed)
