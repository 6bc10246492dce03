"""The project's modules import one another without a cycle (function-level imports count:
a cycle hidden in a function is still a knot to untie)."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def project_modules() -> dict[str, Path]:
    """Module name -> file, for every package under ``src/<distribution>/<package>``."""
    out = {}
    for init in SRC.glob("*/*/__init__.py"):
        pkg_dir = init.parent
        for f in pkg_dir.rglob("*.py"):
            parts = f.relative_to(pkg_dir.parent).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = f
    return out


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``name`` imports (``from a import b``: a.b when it is a module)."""
    found = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}
    return {m for m in found if m in known and m != name}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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


def test_the_checker_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_the_projects_modules():
    mods = project_modules()
    assert {"acrl_sim.tasks.api", "gail_trainer.pipeline.sweep"} <= set(mods)
    graph = {n: imports(n, p, set(mods)) for n, p in mods.items()}
    assert "gail_trainer.report.sweep_report" not in graph["gail_trainer.pipeline.eta"]
    assert cycles(graph) == []
