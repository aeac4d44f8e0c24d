"""The package's layers (issue 38): stages never import each other, core imports no stage,
and there are no import cycles inside ``pipeline``.

The import graph is read from the source with :mod:`ast`: every ``import`` and ``from
... import`` counts, at module level or inside a function (a lazy import is still a
dependency), relative or absolute. ``from P import name`` is an edge to ``P.name`` where
that is a module, else to ``P``. A module's imports of its own parent packages are left
out (``from . import x`` in ``pipeline/fit/staf_fit.py`` is an edge to
``pipeline.fit.x``, not to ``pipeline.fit``).

The stages are ``capture``, ``fit``, ``publish``, ``render`` and ``edit``; ``core`` is
shared by all of them; the command line (``pipeline.cli`` and anything named ``cli*``),
``pipeline.demo``, ``pipeline.gallery``, ``pipeline.__main__`` and ``pipeline`` itself
are the top level and may import anything.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pipeline"
STAGES = ("capture", "fit", "publish", "render", "edit")
SHARED = "core"
TOP_LEVEL = ("pipeline", "pipeline.__main__", "pipeline.demo", "pipeline.gallery")


def _modules() -> dict[str, Path]:
    """``{dotted name: file}`` of every module of ``pipeline/`` (a package by its name)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _targets(module: str, path: Path, node: ast.Import | ast.ImportFrom,
             modules: dict[str, Path]) -> list[str]:
    """The dotted names ``node`` imports (modules where they are, else their package)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if node.level:
        package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        base = package[:len(package) - (node.level - 1)]
        source = ".".join(base + ([node.module] if node.module else []))
    else:
        source = node.module or ""
    return [f"{source}.{alias.name}" if f"{source}.{alias.name}" in modules else source
            for alias in node.names]


def import_graph() -> dict[str, dict[str, int]]:
    """``{module: {imported module of pipeline: first line}}``."""
    modules = _modules()
    graph: dict[str, dict[str, int]] = {name: {} for name in modules}
    for module, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for target in _targets(module, path, node, modules):
                if target != "pipeline" and not target.startswith("pipeline."):
                    continue
                while target not in modules and "." in target:  # an attribute, a C module
                    target = target.rsplit(".", 1)[0]
                if target == module or module.startswith(target + "."):
                    continue  # the module itself or one of its parent packages
                line = graph[module].get(target)
                graph[module][target] = node.lineno if line is None else min(line, node.lineno)
    return graph


def layer(module: str) -> str:
    """``"top"``, ``"core"`` or the stage ``module`` belongs to."""
    parts = module.split(".")
    if module in TOP_LEVEL or parts[1].startswith("cli"):
        return "top"
    return parts[1]


def _where(module: str, target: str, line: int) -> str:
    path = _modules()[module].relative_to(ROOT)
    return f"{module} ({path}:{line}) imports {target}"


def test_every_module_belongs_to_a_layer():
    """A new module under ``pipeline/`` is in a stage, in core, or explicitly top level."""
    unknown = [m for m in import_graph() if layer(m) not in (*STAGES, SHARED, "top")]
    assert not unknown, (f"modules outside the stages {STAGES}, {SHARED!r} and the top "
                         f"level {TOP_LEVEL} + pipeline.cli*: {unknown}")


def test_no_stage_imports_another_stage_or_the_top_level():
    """A stage imports core and itself only: the stages meet in core's types and in the
    folders between them, and the command line puts them together."""
    crossings = [_where(m, t, line) for m, targets in import_graph().items()
                 for t, line in sorted(targets.items())
                 if layer(m) in STAGES and layer(t) not in (layer(m), SHARED)]
    assert not crossings, "stages import other stages:\n  " + "\n  ".join(crossings)


def test_core_imports_no_stage():
    upward = [_where(m, t, line) for m, targets in import_graph().items()
              for t, line in sorted(targets.items())
              if layer(m) == SHARED and layer(t) != SHARED]
    assert not upward, "core imports stages or the top level:\n  " + "\n  ".join(upward)


def _cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    components.append(sorted(component))
    return components


def test_no_import_cycles():
    """No modules of ``pipeline`` import each other round a circle (lazy imports
    included: a circle that only works because one side imports late is still one)."""
    graph = import_graph()
    problems = []
    for component in _cycles(graph):
        members = set(component)
        edges = [_where(m, t, line) for m in component
                 for t, line in sorted(graph[m].items()) if t in members]
        problems.append(f"cycle {' <-> '.join(component)}:\n    " + "\n    ".join(edges))
    assert not problems, "\n  ".join(["import cycles:", *problems])


def test_the_graph_sees_every_kind_of_import(tmp_path, monkeypatch):
    """The graph reader itself: module- and function-level, relative and absolute imports
    are edges; an import of a parent package is not; a cycle and a crossing are found."""
    package = tmp_path / "pipeline"
    for folder in ("core", "fit", "publish"):
        (package / folder).mkdir(parents=True)
        (package / folder / "__init__.py").write_text("")
    (package / "__init__.py").write_text("")
    (package / "core" / "a.py").write_text("from . import b\n")
    (package / "core" / "b.py").write_text("def f():\n    from .a import x\n")
    (package / "fit" / "m.py").write_text("from .. import fit\nfrom ..core.a import y\n")
    (package / "publish" / "p.py").write_text("import os\n\n\ndef g():\n"
                                              "    import pipeline.fit.m\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", package)
    graph = import_graph()
    assert graph["pipeline.core.a"] == {"pipeline.core.b": 1}
    assert graph["pipeline.core.b"] == {"pipeline.core.a": 2}
    assert graph["pipeline.fit.m"] == {"pipeline.core.a": 2}
    assert graph["pipeline.publish.p"] == {"pipeline.fit.m": 5}
    assert _cycles(graph) == [["pipeline.core.a", "pipeline.core.b"]]
    assert layer("pipeline.cli.commands") == layer("pipeline.cli") == "top"
