"""The import graph of ``sare/`` is layered: a module imports only from its own floor or the
floors below it, and no import (a function-level one included) closes a cycle."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SARE = Path(__file__).resolve().parents[1] / "sare"

#: lowest first; a module's floor is that of the longest name listed that holds it (``sare.data``
#: holds ``sare.data.dataset``; ``sare`` is the package's ``__init__`` alone); a module on no floor fails
FLOORS: tuple[tuple[str, ...], ...] = (
    # ground: plain data and small utilities, no sare import above them
    ("sare", "sare.errors", "sare.paths", "sare.atomic", "sare.locking", "sare.value_ranges", "sare.kinds",
     "sare.settings", "sare.fragments", "sare.hookspecs", "sare.precision", "sare.workers", "sare.threads",
     "sare.envrefs", "sare.outdir", "sare.progress"),
    # tensors and geometry
    ("sare.batch", "sare.geometry", "sare.ops"),
    # component contracts and their lookup
    ("sare.interfaces", "sare.registry", "sare.plugins", "sare.provenance"),
    # recipes
    ("sare.recipe_slots", "sare.recipe_schema", "sare.config", "sare.sweep_points", "sare.smoke"),
    # data: formats, preprocessing, datasets
    ("sare.data",),
    # the model
    ("sare.model",),
    # inference: the pipeline from a model to poses
    ("sare.registrar_inputs", "sare.inference"),
    # views of fragments and assemblies
    ("sare.viz",),
    # evaluation: metrics, tables, the evaluator
    ("sare.eval",),
    # training
    ("sare.train",),
    # a run's stages, reassembly, reports
    ("sare.stages", "sare.assemble", "sare.report"),
    # sweeps, and the evaluations they share
    ("sare.sweep", "sare.eval_cache"),
    # the command line
    ("sare.cli",),
    # the installable conformance suite (builds every kind of component)
    ("sare.testing",),
)


def module_name(path: Path) -> str:
    parts = path.relative_to(SARE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(SARE.rglob("*.py"))}


def floor_of(module: str) -> int:
    best, floor = -1, None
    for i, names in enumerate(FLOORS):
        for name in names:
            inside = module == name or (name != "sare" and module.startswith(name + "."))  # "sare" is the package alone
            if inside and len(name) > best:
                best, floor = len(name), i
    if floor is None:
        raise AssertionError(f"{module} is on no floor: add it to FLOORS in {Path(__file__).name}")
    return floor


def imports(module: str) -> list[tuple[str, int, bool]]:
    """``(imported sare module, line, at module level)`` for every import in ``module``."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    top = {id(node) for node in tree.body}
    top |= {id(n) for node in tree.body if isinstance(node, ast.If) for n in ast.walk(node)}  # TYPE_CHECKING blocks
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join([*package.split(".")[: len(package.split(".")) - node.level + 1], *([base] if base else [])])
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in MODULES:
                target = target.rpartition(".")[0]
            if target.startswith("sare") and target != module:
                out.append((target, node.lineno, id(node) in top))
    return out


GRAPH = {module: imports(module) for module in MODULES}


def upward(module: str, graph: dict[str, list[tuple[str, int, bool]]]) -> list[str]:
    """The imports of ``module`` that run up a floor."""
    mine = floor_of(module)
    return [f"{module}:{line} imports {target} (floor {floor_of(target)} > {mine})" for target, line, _ in graph[module] if floor_of(target) > mine]


def cycle(graph: dict[str, list[tuple[str, int, bool]]]) -> str | None:
    """An import cycle of ``graph`` (module-level and function-level imports alike), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(module: str, path: list[str]) -> str | None:
        state[module] = 1
        for target, line, top in graph.get(module, []):
            if state.get(target) == 1:
                loop = " -> ".join([*path[path.index(target):], module, target]) if target in path else f"{module} -> {target}"
                return f"import cycle {loop}: {module}:{line}" + ("" if top else " (a function-level import)")
            if target not in state:
                found = visit(target, [*path, module])
                if found:
                    return found
        state[module] = 2
        return None

    for module in sorted(graph):
        if module not in state:
            found = visit(module, [])
            if found:
                return found
    return None


def test_every_module_is_on_a_floor():
    for module in MODULES:
        floor_of(module)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_import_runs_up_a_floor(module):
    up = upward(module, GRAPH)
    assert not up, "; ".join(up)


def test_no_import_closes_a_cycle():
    """Module-level and function-level imports together form no cycle: a lazy import hides none."""
    assert cycle(GRAPH) is None


def test_the_checks_catch_an_upward_import_and_a_lazy_cycle():
    fake = {"sare.data.dataset": [("sare.eval.metrics", 3, True)], "sare.eval.metrics": [("sare.data.dataset", 9, False)]}
    assert upward("sare.data.dataset", fake) == [f"sare.data.dataset:3 imports sare.eval.metrics (floor {floor_of('sare.eval')} > {floor_of('sare.data')})"]
    assert upward("sare.eval.metrics", fake) == []
    assert cycle(fake) == "import cycle sare.data.dataset -> sare.eval.metrics -> sare.data.dataset: sare.eval.metrics:9 (a function-level import)"
