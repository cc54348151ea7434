"""The package's layers: imports run one way, down LAYERS. The envs need nothing above them, and no two modules import
each other, directly or round a longer circle (imports inside functions and those under ``if TYPE_CHECKING:``
count too: a module typed against another is read with it)."""

from __future__ import annotations

import ast
from pathlib import Path

import hirl

ROOT = Path(hirl.__file__).parent
BELOW_ENVS = ("hirl.envs", "hirl.errors", "hirl.checkpoint", "hirl.spaces")


def _modules() -> dict[str, set[str]]:
    """{module: the hirl modules it imports}."""
    graph: dict[str, set[str]] = {}
    for f in ROOT.rglob("*.py"):
        name = ".".join(("hirl", *f.relative_to(ROOT).with_suffix("").parts)).removesuffix(".__init__")
        deps: set[str] = set()
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("hirl"):
                deps.add(node.module)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.startswith("hirl"))
        graph[name] = deps - {name}
    return graph


def test_the_envs_import_nothing_above_them():
    graph = _modules()
    wrong = {m: sorted(d for d in deps if not d.startswith(BELOW_ENVS))
             for m, deps in graph.items() if m.startswith("hirl.envs")}
    assert not any(wrong.values()), wrong


def test_no_import_circles():
    graph = _modules()
    graph = {m: {d for d in deps if d in graph and d != "hirl"} for m, deps in graph.items()}  # 'hirl' re-exports
    circles = []
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                circles.append([*path[path.index(d):], d] if d in path else [m, d])
            elif d not in state:
                visit(d, [*path, d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not circles, circles


def test_every_hirl_name_the_benchmarks_import_exists():
    """The benchmark scripts are not run by the suite; the names they take from hirl must still be there."""
    import importlib

    missing = []
    for f in sorted((ROOT.parent / "benchmarks").glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("hirl"):
                module = importlib.import_module(node.module)
                missing += [f"{f.name}: {node.module}.{a.name}" for a in node.names if not hasattr(module, a.name)]
    assert not missing, missing


LAYERS = [
    ("hirl.errors", "hirl.spaces", "hirl.checkpoint", "hirl.progress", "hirl.learner_state", "hirl.config",
     "hirl.spawn", "hirl.run_lock", "hirl.rough"),
    ("hirl.envs",),
    ("hirl.collect", "hirl.demos", "hirl.minari_io"),
    ("hirl.options", "hirl.rollouts"),
    ("hirl.evaluate", "hirl.switching", "hirl.agent", "hirl.experts", "hirl.diagnose"),
    ("hirl.hierarchy",),
    ("hirl.report", "hirl.report_video"),
    ("hirl.commands",),
    ("hirl.pipeline", "hirl.sweep", "hirl.sweep_plan", "hirl.sweep_tables"),
    ("hirl.cli",),
]
"""The package's layers, bottom first: a module imports from its own layer or those below, never above."""


def _layer(module: str) -> int:
    for i, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    raise AssertionError(f"{module} is in no layer: add it to LAYERS")


def test_imports_point_down_the_layers():
    graph = _modules()
    up = {m: sorted(d for d in deps if d != "hirl" and _layer(d) > _layer(m))
          for m, deps in graph.items() if m != "hirl"}
    assert not any(up.values()), {m: d for m, d in up.items() if d}
