"""The layout's import direction (README, "Layout"), checked on every module's parsed imports.

Layers, from the ground up; a module may import its own layer and the layers below it,
never one above::

    0  dbc/, daemon/config.py, daemon/atomicfile.py, daemon/commands.py, daemon/__init__.py
    1  drivers/                    (never daemon: it owns the values the wire defines)
    2  daemon/paths/
    3  daemon/core/, daemon/planning/
    4  daemon/telemetry/, daemon/recording/
    5  daemon/service/, daemon/ntrip/, hil/
    6  daemon/cli/, daemon/config_docs.py (the command-line tools)
    7  benchmarks/

Packages of one layer may import each other, but no two packages import each other
(directly or round a circle).  daemon/core/ never reads a clock nor imports a module
that does I/O (the service, sockets, files, processes, threads, ``time``).

Every import counts: at module level, inside functions and under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("dbc", "daemon", "drivers", "hil", "benchmarks")

# module prefix -> (package, layer); the longest matching prefix places a module
PLACES: dict[str, tuple[str, int]] = {
    "dbc": ("dbc", 0),
    "daemon.config": ("daemon.config", 0),
    "daemon.atomicfile": ("daemon.atomicfile", 0),
    "daemon.commands": ("daemon.commands", 0),
    "drivers": ("drivers", 1),
    "daemon.paths": ("daemon.paths", 2),
    "daemon.core": ("daemon.core", 3),
    "daemon.planning": ("daemon.planning", 3),
    "daemon.telemetry": ("daemon.telemetry", 4),
    "daemon.recording": ("daemon.recording", 4),
    "daemon.service": ("daemon.service", 5),
    "daemon.ntrip": ("daemon.ntrip", 5),
    "hil": ("hil", 5),
    "daemon.cli": ("daemon.cli", 6),
    "daemon.config_docs": ("daemon.config_docs", 6),
    "benchmarks": ("benchmarks", 7),
}
# what daemon/core/ may not import: the service (layer rule) and modules that do I/O
CORE_FORBIDDEN = ("time", "datetime", "socket", "select", "selectors", "subprocess",
                  "threading", "multiprocessing", "os", "io", "pathlib", "shutil", "tempfile",
                  "sqlite3", "serial", "daemon.paths.codec", "daemon.paths.store")
CLOCK_READS = {("time", "monotonic"), ("time", "monotonic_ns"), ("time", "time"),
               ("time", "time_ns"), ("time", "perf_counter"), ("time", "perf_counter_ns"),
               ("datetime", "now"), ("datetime", "utcnow"), ("date", "today")}


@dataclass(frozen=True)
class Edge:
    source: str  # importing module
    target: str  # imported project module
    line: int


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def source_files() -> list[Path]:
    return sorted(p for top in SOURCES for p in (ROOT / top).rglob("*.py"))


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in source_files()}


def place(module: str) -> tuple[str, int] | None:
    """The (package, layer) of a project module, None if no prefix places it."""
    if module == "daemon":  # daemon/__init__.py: the version
        return "daemon", 0
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        found = PLACES.get(".".join(parts[:n]))
        if found is not None:
            return found
    return None


def imported(tree: ast.AST, known: Iterable[str]) -> Iterator[tuple[str, int]]:
    """(project module, line) of every import in ``tree``; ``from a import b`` names the
    module ``a.b`` when there is one, else ``a``."""
    known = set(known)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                yield (sub if sub in known else node.module), node.lineno


def edges() -> list[Edge]:
    found = modules()
    out = []
    for name, path in found.items():
        tree = ast.parse(path.read_text(), str(path))
        for target, line in imported(tree, found):
            if target.split(".")[0] in SOURCES and target != name:
                out.append(Edge(name, target, line))
    return out


def upward(all_edges: Iterable[Edge]) -> list[str]:
    """Every import of a higher layer (and of a module no layer places)."""
    bad = []
    for e in all_edges:
        src, dst = place(e.source), place(e.target)
        if src is None or dst is None:
            bad.append(f"{e.source}:{e.line} -> {e.target}: not placed in a layer (PLACES)")
        elif dst[1] > src[1]:
            bad.append(f"{e.source}:{e.line} imports {e.target}: layer {src[1]} ({src[0]}) "
                       f"-> layer {dst[1]} ({dst[0]})")
    return bad


def package_cycles(all_edges: Iterable[Edge]) -> list[list[str]]:
    """The circles in the graph of packages (``PLACES``' first elements), each once."""
    graph: dict[str, set[str]] = {}
    for e in all_edges:
        src, dst = place(e.source), place(e.target)
        if src is not None and dst is not None and src[0] != dst[0]:
            graph.setdefault(src[0], set()).add(dst[0])
    cycles: list[list[str]] = []
    seen: set[frozenset[str]] = set()

    def walk(node: str, trail: list[str]) -> None:
        for nxt in sorted(graph.get(node, ())):
            if nxt in trail:
                cycle = trail[trail.index(nxt):]
                if frozenset(cycle) not in seen:
                    seen.add(frozenset(cycle))
                    cycles.append([*cycle, nxt])
            else:
                walk(nxt, [*trail, nxt])

    for start in sorted(graph):
        walk(start, [start])
    return cycles


def core_io(path: Path) -> list[str]:
    """What a daemon/core module imports or calls that does I/O or reads a clock."""
    tree = ast.parse(path.read_text(), str(path))
    bad = []
    for target, line in imported(tree, ()):
        if any(target == f or target.startswith(f + ".") for f in CORE_FORBIDDEN):
            bad.append(f"{path.name}:{line} imports {target}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and \
                (node.value.id, node.attr) in CLOCK_READS:
            bad.append(f"{path.name}:{node.lineno} reads the clock ({node.value.id}.{node.attr})")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and \
                node.func.id == "open":
            bad.append(f"{path.name}:{node.lineno} opens a file")
    return bad


# --------------------------------------------------------------------------- the tree


ALL_EDGES = edges()


def test_every_module_has_a_place() -> None:
    unplaced = sorted(m for m in modules() if place(m) is None)
    assert not unplaced, f"add to PLACES (and the README's Layout): {unplaced}"


def test_imports_run_down_the_layers() -> None:
    assert upward(ALL_EDGES) == []


def test_no_import_cycles_between_packages() -> None:
    assert package_cycles(ALL_EDGES) == []


def test_drivers_never_import_daemon() -> None:
    assert [e for e in ALL_EDGES if e.source.startswith("drivers")
            and e.target.split(".")[0] == "daemon"] == []


def test_core_reads_no_clock_and_does_no_io() -> None:
    bad = [line for p in sorted((ROOT / "daemon" / "core").rglob("*.py")) for line in core_io(p)]
    assert bad == []


def test_old_module_paths_are_gone() -> None:
    """No shims: the modules the layout moved exist only at their new paths."""
    old = ("runtime", "statemachine", "safety", "stopramp", "estimation", "guidance",
           "ratekeeper", "interlock", "clock", "states", "faults", "fault_table", "refpath",
           "pathfile", "pathstore", "recording_tap", "replay", "service", "main",
           "control_socket", "control_process", "control_worker", "realtime", "sdnotify",
           "logs", "recorder", "config_reference", "engage", "progress")
    left = [n for n in old if (ROOT / "daemon" / f"{n}.py").exists()]
    left += [p for p in ("daemon/control", "drivers/records.py", "hil/plant/faults.py")
             if (ROOT / p).exists()]
    assert left == []


# --------------------------------------------------------------------------- the checker


def test_checker_finds_an_upward_import() -> None:
    planted = [Edge("drivers.values", "daemon.core.modes", 1),
               Edge("daemon.core.loop", "daemon.service.clock", 2),
               Edge("daemon.service.daemon", "daemon.core.loop", 3)]  # downward: fine
    assert upward(planted) == [
        "drivers.values:1 imports daemon.core.modes: layer 1 (drivers) -> layer 3 (daemon.core)",
        "daemon.core.loop:2 imports daemon.service.clock: layer 3 (daemon.core) -> "
        "layer 5 (daemon.service)"]


def test_checker_finds_a_cycle_and_an_unplaced_module() -> None:
    planted = [Edge("daemon.core.loop", "daemon.planning.grid", 1),
               Edge("daemon.planning.search", "daemon.core.guidance", 2)]
    assert upward(planted) == []  # one layer ...
    assert package_cycles(planted) == [["daemon.core", "daemon.planning", "daemon.core"]]
    assert upward([Edge("daemon.tools", "daemon.core.loop", 3)]) == [
        "daemon.tools:3 -> daemon.core.loop: not placed in a layer (PLACES)"]


@pytest.mark.parametrize(("code", "found"), [
    ("import time\n", "imports time"),
    ("from daemon.service.clock import MonotonicClock\n", None),  # the layer rule's part
    ("import datetime\nx = datetime.datetime.now()\n", "imports datetime"),
    ("def f(t):\n    return t.monotonic()\n", None),  # a clock passed in is fine
    ("def f():\n    return open('x')\n", "opens a file"),
    ("from pathlib import Path\n", "imports pathlib"),
])
def test_checker_finds_io_in_the_core(tmp_path: Path, code: str, found: str | None) -> None:
    module = tmp_path / "m.py"
    module.write_text(code)
    bad = core_io(module)
    assert (found is None and bad == []) or any(found in b for b in bad), bad
