"""The package's import graph has no circle.

Every `import` of a `ustar_train` module is an edge, those inside functions included (a
deferred import hides a circle from Python but not from the reader), read from the source
with `ast`, so nothing is executed.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "ustar_train"


def import_graph() -> dict[str, set[str]]:
    """Module name -> names of the package modules it imports anywhere in its source."""
    modules = {p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    graph: dict[str, set[str]] = {}
    for name in sorted(modules):
        tree = ast.parse((PACKAGE / f"{name}.py").read_text(encoding="utf-8"))
        deps: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level == 1 or node.module == "ustar_train":
                    base = node.module if node.level == 1 else None
                    # `from . import x` / `from ustar_train import x` name modules directly.
                    targets = [a.name for a in node.names] if base is None else [base]
                elif node.module and node.module.startswith("ustar_train."):
                    targets = [node.module.split(".")[1]]
                else:
                    targets = []
            elif isinstance(node, ast.Import):
                targets = [a.name.split(".")[1] for a in node.names if a.name.startswith("ustar_train.")]
            else:
                continue
            deps.update(t.split(".")[0] for t in targets if t.split(".")[0] in modules)
        deps.discard(name)
        graph[name] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle as [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for d in sorted(graph[n]):
            if state.get(d) == 1:
                return path[path.index(d):] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        path.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_no_import_circle():
    graph = import_graph()
    assert "model" in graph and graph["model"], "the graph reader found no imports"
    cycle = find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


if __name__ == "__main__":
    for mod, deps in import_graph().items():
        print(f"{mod}: {', '.join(sorted(deps)) or '-'}")
    print("circle:", find_cycle(import_graph()))
