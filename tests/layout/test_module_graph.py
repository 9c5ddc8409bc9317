"""The crate's module graph has no import circles (issue 21): neither between the top-level
modules of ``src/`` nor between the modules inside each of them. Edges are the ``crate::X``
and ``super::X`` paths in code (comments and test modules left out), resolved to the module
they name; a new circle fails here naming it.
"""

import collections
import os
import pathlib
import re

SRC = pathlib.Path(os.environ.get("LPS_SRC", pathlib.Path(__file__).resolve().parents[2] / "src"))


def module_of(path: pathlib.Path) -> tuple:
    """`src/serve/engine/cost.rs` -> ("serve", "engine", "cost"); mod.rs names its directory."""
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "mod":
        parts.pop()
    return tuple(parts)


def code(path: pathlib.Path) -> str:
    return "\n".join(line for line in path.read_text().splitlines() if not line.strip().startswith("//"))


def edges():
    modules = {}
    for path in SRC.rglob("*.rs"):
        if "tests" in path.relative_to(SRC).parts or path.name == "tests.rs" or path.name in ("main.rs", "lib.rs"):
            continue
        modules[module_of(path)] = path
    names = set(modules)
    graph = collections.defaultdict(set)
    for module, path in modules.items():
        text = code(path)
        targets = [tuple(m.split("::")) for m in re.findall(r"crate::((?:[a-z_0-9]+::)*[a-z_0-9]+)", text)]
        # `super` is the parent of the module (a file's or a directory's mod.rs alike).
        targets += [module[:-1] + tuple(m.split("::")) for m in re.findall(r"\bsuper::((?:[a-z_0-9]+::)*[a-z_0-9]+)", text)]
        for target in targets:
            # The longest prefix that is a module.
            for n in range(len(target), 0, -1):
                if target[:n] in names:
                    graph[module].add(target[:n])
                    break
    return names, graph


def collapse(graph, level_of):
    """Edges between the groups `level_of(module)` (self-edges dropped)."""
    out = collections.defaultdict(set)
    for a, targets in graph.items():
        for b in targets:
            ga, gb = level_of(a), level_of(b)
            if ga is not None and gb is not None and ga != gb:
                out[ga].add(gb)
    return out


def cycles(graph):
    found, state, stack = [], {}, []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                found.append(stack[stack.index(v):] + [v])
            elif v not in state:
                visit(v)
        stack.pop()
        state[u] = 2

    for u in sorted(graph):
        if u not in state:
            visit(u)
    return found


def test_the_top_level_modules_import_each_other_without_circles():
    _, graph = edges()
    top = collapse(graph, lambda m: m[0])
    assert top, "no edges found: the parser is broken"
    assert "steer" not in top["serve"], "serve reaches steer"
    assert cycles(top) == []


def test_the_modules_inside_each_top_level_module_import_without_circles():
    names, graph = edges()
    for top in sorted({m[0] for m in names}):
        inner = collapse(graph, lambda m: m[:2] if m[0] == top and len(m) >= 2 else None)
        assert cycles(inner) == [], top


def test_a_circle_is_found_when_there_is_one():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
