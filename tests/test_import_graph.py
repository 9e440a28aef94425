"""The import graph of the repository: no cycle between files, no arrow from a lower room to a higher one.

Every ``import`` statement counts, at module top or inside a function (an
import inside a function is still a dependency; it only hides it). The graph
is read from the source with :mod:`ast`, nothing is imported.

Rooms, lowest first (a module may import its own room and the rooms below)::

    scenes < renderer < calib < benchmarks

and inside :mod:`calib`::

    solve            the arrow (Schur) solver: pure numpy
    < leaf           errors, model, plugins (the shared plug-in machinery), covariance,
                     observations, result: the data types every room passes around
    < detection      images -> observations
    < zhang          Zhang's calibrator
    < photometric    the photometric calibrator (starts from zhang; reads images like detection)
    < uncertainty    covariance of any result, projection uncertainty, the bound
    < formats        export to other programs' files
    < calibrators    the registry of calibrators by name, OpenCV, mrcal, plug-in calibrators
    < cli            ``zhangbench calibrate`` (calib/cli.py)

An edge ``a -> b`` is counted to ``b``'s file and to the ``__init__`` of every
package of ``b`` that ``a`` is not itself inside (importing ``calib.zhang.lm``
runs ``calib/zhang/__init__.py``, which imports the pipeline).
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TOP_ROOMS = ("scenes", "renderer", "calib", "benchmarks")
CALIB_ROOMS = ("solve", "leaf", "detection", "zhang", "photometric", "uncertainty", "formats", "calibrators", "cli")
CALIB_LEAF = {"__init__", "errors", "model", "plugins", "covariance", "observations", "result"}


def module_files() -> dict[str, Path]:
    """``{dotted module name: file}`` of every module in the four rooms."""
    mods = {}
    for top in TOP_ROOMS:
        for path in sorted((REPO / top).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1] + ["__init__"]
            mods[".".join(parts)] = path
    return mods


def _resolve(name: str, mods: dict[str, Path]) -> str | None:
    """The file module a dotted name lands in (``pkg`` -> ``pkg.__init__``), or None outside the rooms."""
    parts = name.split(".")
    while parts:
        dotted = ".".join(parts)
        if dotted in mods:
            return dotted
        if dotted + ".__init__" in mods:
            return dotted + ".__init__"
        parts.pop()
    return None


def _package_of(mod: str) -> str:
    parts = mod.split(".")
    return ".".join(parts[:-1])


def imported_names(path: Path, mod: str) -> set[str]:
    """Every dotted name ``path`` imports (``from a import b`` gives ``a.b``: module ``a.b``, or ``a`` itself)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = _package_of(mod)
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module
            names.update(f"{stem}.{a.name}" for a in node.names)  # resolves to ``stem`` when a.name is no module
    return names


def import_graph() -> dict[str, set[str]]:
    """``{module: modules it imports}`` over the four rooms (package ``__init__`` files included)."""
    mods = module_files()
    graph: dict[str, set[str]] = {}
    for mod, path in mods.items():
        out = set()
        for name in imported_names(path, mod):
            target = _resolve(name, mods)
            if target is None or target == mod:
                continue
            if target.endswith(".__init__") and mod.startswith(target[: -len("__init__")]):
                continue  # its own package (already being initialised)
            out.add(target)
            # the packages the import runs on the way, unless ``mod`` is already inside them
            parts = target.split(".")[:-1] if target.endswith(".__init__") else target.split(".")
            for k in range(1, len(parts)):
                pkg = ".".join(parts[:k])
                init = pkg + ".__init__"
                if init in mods and not mod.startswith(pkg + ".") and init != mod:
                    out.add(init)
        graph[mod] = out
    return graph


def room(mod: str) -> tuple[int, int]:
    """``(top room, calib room)`` ranks of a module (the calib rank is 0 outside calib)."""
    parts = mod.split(".")
    top = TOP_ROOMS.index(parts[0])
    if parts[0] != "calib":
        return top, 0
    second = parts[1]
    if second in CALIB_LEAF:
        return top, CALIB_ROOMS.index("leaf")
    return top, CALIB_ROOMS.index(second)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules (first == last), or None."""
    WHITE, GREY, BLACK = 0, 1, 2
    colour = dict.fromkeys(graph, WHITE)
    stack: list[str] = []

    def visit(node):
        colour[node] = GREY
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if colour.get(nxt) == GREY:
                return stack[stack.index(nxt):] + [nxt]
            if colour.get(nxt) == WHITE:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        colour[node] = BLACK
        return None

    for node in sorted(graph):
        if colour[node] == WHITE:
            found = visit(node)
            if found:
                return found
    return None


def test_every_calib_module_has_a_room():
    unknown = [m for m in import_graph() if m.startswith("calib.") and m.split(".")[1] not in CALIB_LEAF
               and m.split(".")[1] not in CALIB_ROOMS]
    assert not unknown, f"calib modules outside every room (add them to CALIB_ROOMS/CALIB_LEAF): {unknown}"


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_no_arrow_to_a_higher_room():
    up = sorted(f"{a} -> {b}" for a, outs in import_graph().items() for b in outs if room(b) > room(a))
    assert not up, "imports from a lower room to a higher one:\n  " + "\n  ".join(up)


def test_the_check_sees_cycles_and_up_arrows():
    """The checks themselves: a made-up cycle and a made-up up-arrow are found."""
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert room("calib.uncertainty.bound") > room("calib.zhang.lm") > room("calib.result") > room("calib.solve.arrow")
    assert room("benchmarks.score") > room("calib.cli") > room("renderer.scene") > room("scenes.camera")
    # a function-level import is an edge, and ``calib.zhang.lm`` runs calib/zhang/__init__.py
    graph = import_graph()
    assert "calib.zhang.__init__" in graph["calib.uncertainty.parameters"]
    assert "scenes.grid" in graph["calib.uncertainty.bound"]
