"""No import circle inside ``siu3r_core``: every module's imports, at any depth (function-level ones included,
since a lazy import is still a dependency), form an acyclic graph, so imports point one way."""

from __future__ import annotations

import ast
from pathlib import Path

import siu3r_core


def module_graph(package_dir: Path) -> dict[str, set[str]]:
    """{module: modules of the same top-level package it imports} from the source files' ASTs.

    Counts ``import a.b``, ``from a import b`` (``a.b`` when that is a module, else ``a``), relative imports and
    ``importlib.import_module("a.b")`` with a literal name, wherever they appear in the file.
    """
    top = package_dir.name
    modules: dict[str, tuple[Path, bool]] = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        modules[".".join(parts[:-1] if is_package else parts)] = (path, is_package)

    graph: dict[str, set[str]] = {}
    for name, (path, is_package) in modules.items():
        package = name if is_package else name.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    deps.add(sub if sub in modules else target)
            elif (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "import_module"
                and node.args
                and isinstance(node.args[0], ast.Constant)
                and isinstance(node.args[0].value, str)
            ):
                deps.add(node.args[0].value)
        graph[name] = {d for d in deps if d in modules and d != name and d.split(".")[0] == top}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle as [a, b, ..., a], or None when the graph is acyclic (iterative DFS)."""
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done
    for root in sorted(graph):
        if state.get(root):
            continue
        path, stack = [root], [iter(sorted(graph[root]))]
        state[root] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph[nxt])))
    return None


def test_siu3r_core_has_no_import_cycle():
    graph = module_graph(Path(siu3r_core.__file__).parent)
    assert len(graph) > 50 and "siu3r_core.text.registry" in graph["siu3r_core.text"]  # the walk saw the tree
    cycle = find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_text_encoders_import_one_way():
    graph = module_graph(Path(siu3r_core.__file__).parent)
    assert "siu3r_core.text.minilm" in graph["siu3r_core.text.registry"]
    assert "siu3r_core.text.base" in graph["siu3r_core.text.minilm"]
    assert not graph["siu3r_core.text.base"] & {"siu3r_core.text.minilm", "siu3r_core.text.registry"}


def test_detector_sees_a_lazy_circle(tmp_path):
    """The old text/base <-> text/minilm shape: base imports minilm inside a function, minilm imports base."""
    pkg = tmp_path / "pkg"
    (pkg / "text").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "text" / "__init__.py").write_text("from .base import get\n")
    (pkg / "text" / "base.py").write_text("def get():\n    from .minilm import Enc\n    return Enc\n")
    (pkg / "text" / "minilm.py").write_text("from .base import get\n\nclass Enc:\n    pass\n")
    (pkg / "other.py").write_text("import importlib\nm = importlib.import_module('pkg.text.base')\n")
    graph = module_graph(pkg)
    assert graph["pkg.other"] == {"pkg.text.base"}
    assert find_cycle(graph) in (
        ["pkg.text.base", "pkg.text.minilm", "pkg.text.base"],
        ["pkg.text.minilm", "pkg.text.base", "pkg.text.minilm"],
    )
    (pkg / "text" / "base.py").write_text("def get():\n    return None\n")
    assert find_cycle(module_graph(pkg)) is None


def test_ownership_knows_the_format_names_it_cannot_import():
    """io.ownership spells the bundle and native-checkpoint format names itself (importing them made circles)."""
    from siu3r_core.checkpoints.native import FORMAT_NAME as CHECKPOINT_FORMAT
    from siu3r_core.io.bundle import FORMAT_NAME as BUNDLE_FORMAT
    from siu3r_core.io.ownership import BUNDLE_FORMAT as OWNERSHIP_BUNDLE
    from siu3r_core.io.ownership import NATIVE_CHECKPOINT_FORMAT

    assert NATIVE_CHECKPOINT_FORMAT == CHECKPOINT_FORMAT and OWNERSHIP_BUNDLE == BUNDLE_FORMAT
