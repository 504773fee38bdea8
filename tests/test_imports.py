"""The shape of ``nets/`` read from its source (ast, nothing imported): imports flow one way, no cycles.

Every import statement counts, those inside functions too (a lazy import is still a dependency).
The layers, as ``nets/__init__.py`` states them: core <- runtime; core <- models <- engine <- training;
runtime <- training; everything <- evaluation. ``nets.retarget`` is the command's SPEC 7 name for the runtime.
"""
import ast
import sys
from pathlib import Path

import pytest

NETS = Path(__file__).resolve().parent.parent / "nets"

# the nets modules each layer may import (by first component after "nets")
ALLOWED = {
    "core": {"core"},
    "runtime": {"core", "runtime"},
    "retarget": {"core", "runtime"},
    "models": {"core", "models"},
    "engine": {"core", "models", "engine"},
    "training": {"core", "runtime", "models", "engine", "training"},
    "evaluation": {"core", "runtime", "retarget", "models", "engine", "training", "evaluation"},
}
# what the shipped part (numpy runtime, in a stock Blender's Python) may import besides the standard library
SHIPPED_THIRD_PARTY = {"numpy", "trimesh"}
FORBIDDEN_EVERYWHERE = {"bpy", "mathutils", "bmesh", "addon", "ops", "panels", "dev", "tests"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(NETS.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(NETS.rglob("*.py"))}


def layer(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def top_level_names(mod: str) -> set:
    """Names a module binds at its top level (defs, classes, assignments, imports)."""
    tree = ast.parse(MODULES[mod].read_text())
    names = set()
    for n in tree.body:
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(n.name)
        elif isinstance(n, (ast.Assign, ast.AnnAssign)):
            for t in (n.targets if isinstance(n, ast.Assign) else [n.target]):
                names |= {x.id for x in ast.walk(t) if isinstance(x, ast.Name)}
        elif isinstance(n, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in n.names}
    return names


def imports(mod: str):
    """(nets modules imported, other top-level modules imported, problems) of one nets module."""
    path = MODULES[mod]
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    internal, external, problems = set(), set(), []
    for n in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(n, ast.Import):
            for a in n.names:
                (internal if a.name.split(".")[0] == "nets" else external).add(a.name if a.name.startswith("nets")
                                                                              else a.name.split(".")[0])
        elif isinstance(n, ast.ImportFrom):
            if n.level:
                base = pkg.split(".")
                if n.level - 1 >= len(base):
                    problems.append(f"{mod}:{n.lineno}: relative import reaches above nets")
                    continue
                base = ".".join(base[:len(base) - (n.level - 1)] + ([n.module] if n.module else []))
            else:
                base = n.module
            if base.split(".")[0] != "nets":
                external.add(base.split(".")[0])
                continue
            if base not in MODULES:
                problems.append(f"{mod}:{n.lineno}: {base} does not exist")
                continue
            for a in n.names:
                sub = f"{base}.{a.name}"
                if sub in MODULES:
                    internal.add(sub)
                elif a.name != "*" and a.name not in top_level_names(base):
                    problems.append(f"{mod}:{n.lineno}: {base} has no {a.name}")
                else:
                    internal.add(base)
    # a package's own __init__ runs before any of its modules: not a dependency of theirs
    internal = {m for m in internal if not mod.startswith(m + ".")} - {mod}
    for m in internal:
        if m not in MODULES:
            problems.append(f"{mod}: imports {m}, which does not exist")
    return internal, external, problems


GRAPH = {m: imports(m) for m in MODULES}


def test_every_nets_import_resolves_and_stays_inside_nets():
    problems = [p for _, _, ps in GRAPH.values() for p in ps]
    for m, (_, ext, _) in GRAPH.items():
        problems += [f"{m} imports {x}" for x in sorted(ext & FORBIDDEN_EVERYWHERE)]
        src = MODULES[m].read_text()
        if "sys.path" in src:
            problems.append(f"{m} edits or reads sys.path")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("lay", sorted(ALLOWED))
def test_layering(lay):
    bad = [f"{m} imports {d}" for m, (internal, _, _) in GRAPH.items() if layer(m) == lay
           for d in sorted(internal) if layer(d) not in ALLOWED[lay] and d != "nets"]
    assert not bad, "\n".join(bad)


def test_the_shipped_part_needs_only_numpy_and_trimesh():
    """core, runtime and nets.retarget run in a stock Blender's Python: no torch, roma, anny, scipy, safetensors."""
    std = set(sys.stdlib_module_names) | {"__future__"}
    bad = [f"{m} imports {x}" for m, (_, ext, _) in GRAPH.items() if layer(m) in ("core", "runtime", "retarget")
           for x in sorted(ext - std - SHIPPED_THIRD_PARTY)]
    assert not bad, "\n".join(bad)


def find_cycle(graph: dict):
    """A cycle of the directed graph {node: successors} as a list of nodes, or None."""
    state, stack = {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for s in sorted(graph.get(n, ())):
            if state.get(s) == 1:
                return stack[stack.index(s):] + [s]
            if s not in state:
                c = visit(s)
                if c:
                    return c
        state[n] = 2
        stack.pop()
        return None

    for n in sorted(graph):
        if n not in state:
            c = visit(n)
            if c:
                return c
    return None


def test_no_import_cycle_between_modules():
    cycle = find_cycle({m: internal for m, (internal, _, _) in GRAPH.items()})
    assert cycle is None, " -> ".join(cycle)


def test_no_import_cycle_between_subpackages():
    pk = {}
    for m, (internal, _, _) in GRAPH.items():
        pk.setdefault(layer(m), set()).update(layer(d) for d in internal if layer(d) != layer(m))
    cycle = find_cycle(pk)
    assert cycle is None, " -> ".join(cycle)


def test_cycle_finder_finds_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None
