"""The layout rules, held: no import circle anywhere in the project, at most 7 floors in the
house picture of `gcs/`, no module of `gcs/` over 500 lines, and no abort text parsed.

A room is a top-level module of `gcs/` or one of its folders (with everything inside it), and
`mission` and `learner`; room A stands on room B when a module of A imports one of B (imports
inside functions and under TYPE_CHECKING count). The floor of a room is 1 + the highest floor
it stands on. Inside a room, the modules hold no circle either.
"""

from __future__ import annotations

import ast
import re
from functools import cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("gcs", "mission", "learner")
MAX_FLOORS = 7
MAX_LINES = 500


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in (REPO / pkg).rglob("*.py"):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The project modules `name` imports (the longest module prefix of each import)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)
    out = set()
    for mod in found:
        while mod and mod not in MODULES:
            mod = mod.rpartition(".")[0]
        if mod and mod != name:
            out.add(mod)
    return out


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _room(module: str) -> str:
    parts = module.split(".")
    if parts[0] != "gcs":
        return parts[0]
    if len(parts) >= 2 and (REPO / "gcs" / parts[1]).is_dir():
        return ".".join(parts[:2])
    return module


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


ROOMS: dict[str, set[str]] = {}
for _mod, _deps in GRAPH.items():
    _a = _room(_mod)
    ROOMS.setdefault(_a, set())
    for _dep in _deps:
        _b = _room(_dep)
        if _b != _a:
            ROOMS[_a].add(_b)


@cache
def floor(room: str) -> int:
    return 1 + max((floor(r) for r in ROOMS[room]), default=0)


def test_no_import_circle_between_modules_or_rooms() -> None:
    assert _cycles(GRAPH) == []
    assert _cycles(ROOMS) == []


def test_at_most_seven_floors() -> None:
    floors = {room: floor(room) for room in ROOMS}
    assert max(floors.values()) <= MAX_FLOORS, sorted(floors.items(), key=lambda kv: -kv[1])


def test_no_module_of_the_shell_over_500_lines() -> None:
    long = {
        str(p.relative_to(REPO)): n
        for name, p in MODULES.items()
        if name.startswith("gcs") and (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert long == {}


def test_no_abort_text_is_parsed() -> None:
    """Causes are typed (`gcs.engine.safety.policy.Cause`): no code in gcs/ looks at the words of
    an abort, a reason or a status to decide anything."""
    pattern = re.compile(
        r"\b(reason|detail|why|status|abort)\w*\.(startswith|endswith|removeprefix|split|partition)\("
    )
    hits = [
        f"{p.relative_to(REPO)}:{i}"
        for p in (REPO / "gcs").rglob("*.py")
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if pattern.search(line) or "cause_of(" in line
    ]
    assert hits == []


def test_the_core_does_no_io_and_tools_never_import_the_shell() -> None:
    for name, deps in GRAPH.items():
        if name.split(".")[0] in ("mission", "learner"):
            assert not any(d.startswith("gcs") for d in deps), (name, deps)
    for path in (REPO / "tools").rglob("*.py"):
        if path.name.startswith("bench_"):
            continue  # the benchmarks measure the GCS
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert not node.module.startswith("gcs"), (path, node.module)
            if isinstance(node, ast.Import):
                assert not any(a.name.startswith("gcs") for a in node.names), path


def test_the_house_picture() -> None:
    """The README's picture of `gcs/` is the rooms on their floors, as the imports make them."""
    by_floor: dict[int, list[str]] = {}
    for room in ROOMS:
        by_floor.setdefault(floor(room), []).append(room)
    picture = "\n".join(
        f"{f}  " + "  ".join(sorted(by_floor[f])) for f in sorted(by_floor, reverse=True)
    )
    readme = (REPO / "README.md").read_text()
    m = re.search(r"<!-- house -->\n```\n(.*?)\n```\n<!-- /house -->", readme, re.S)
    assert m, "README.md has no <!-- house --> picture"
    assert m.group(1) == picture, picture
