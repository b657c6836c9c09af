"""The project's import graph: no circle, and no import inside a function unless it says why it must
be lazy. Read from the source with ``ast`` (every ``import`` statement, module level and inside
functions; ``if TYPE_CHECKING:`` blocks are for type checkers and left out), so an import hidden in
a function cannot hide a circle."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("envs", "lt_sac", "experiments", "benchmarks")


def module_files() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the project's packages."""
    out = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports_of(path: Path, modules: dict[str, Path], root: Path = REPO) -> list[tuple[str, int, bool]]:
    """(imported project module, line, inside a function) for every import in ``path`` (a file
    under ``root``) of a module in ``modules``."""
    name = ".".join(path.relative_to(root).with_suffix("").parts)
    package = name.rsplit(".", 1)[0] if path.name != "__init__.py" else name.removesuffix(".__init__")
    found = []

    def visit(node: ast.AST, in_function: bool):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                continue
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for alias in child.names:
                    found.append((alias.name, child.lineno, in_function))
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - child.level + 1]
                                    + ([base] if base else []))
                for alias in child.names:
                    target = f"{base}.{alias.name}"
                    found.append((target if target in modules else base, child.lineno, in_function))
            visit(child, inner)

    visit(ast.parse(path.read_text()), False)
    return [(m, line, f) for m, line, f in found if m in modules]


def test_the_import_graph_has_no_circle():
    modules = module_files()
    graph = {m: sorted({t for t, _, _ in imports_of(p, modules) if t != m}) for m, p in modules.items()}
    state: dict[str, str] = {}
    stack: list[str] = []

    def dfs(m: str):
        state[m] = "open"
        stack.append(m)
        for t in graph[m]:
            if state.get(t) == "open":
                cycle = stack[stack.index(t):] + [t]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if t not in state:
                dfs(t)
        stack.pop()
        state[m] = "done"

    for m in graph:
        if m not in state:
            dfs(m)
    assert {"lt_sac.trainer", "lt_sac.training_loop", "envs.nav_env"} <= set(graph)
    assert "lt_sac.sweep" in graph["lt_sac.training_loop"]  # the graph sees real edges


def test_envs_never_imports_lt_sac():
    modules = module_files()
    for m, path in modules.items():
        if m.split(".")[0] == "envs":
            bad = [t for t, _, _ in imports_of(path, modules) if t.split(".")[0] == "lt_sac"]
            assert not bad, f"{m} imports {bad}"


def test_imports_inside_functions_say_why_they_are_lazy():
    modules = module_files()
    unexplained = []
    for m, path in modules.items():
        lines = path.read_text().splitlines()
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for inner in ast.walk(node):
                if isinstance(inner, (ast.Import, ast.ImportFrom)):
                    # a comment saying why, on the line or above it within the function
                    said = [line for line in lines[node.lineno - 1:inner.lineno] if "#" in line]
                    if not any("lazy" in line.lower() for line in said):
                        unexplained.append(f"{path.relative_to(REPO)}:{inner.lineno}")
    assert not unexplained, "imports inside functions without a 'lazy: why' comment: " + \
        ", ".join(sorted(set(unexplained)))


def test_the_checker_finds_a_circle_and_a_hidden_import(tmp_path):
    """The checks above can fail: a two-module circle through an import inside a function."""
    pkg = tmp_path / "lt_sac"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from lt_sac.b import g\n")
    (pkg / "b.py").write_text("def g():\n    from lt_sac import a\n    return a\n")
    modules = {"lt_sac": pkg / "__init__.py", "lt_sac.a": pkg / "a.py", "lt_sac.b": pkg / "b.py"}
    edges = {m: {t for t, _, _ in imports_of(p, modules, tmp_path)} for m, p in modules.items()}
    hidden = [f for _, _, f in imports_of(pkg / "b.py", modules, tmp_path)]
    assert "lt_sac.b" in edges["lt_sac.a"] and "lt_sac.a" in edges["lt_sac.b"]
    assert hidden == [True]


def test_importing_the_project_prints_nothing():
    """brax's env registry imports mujoco.mjx, which prints 'Failed to import warp' twice when the
    optional warp package is absent; importing lt-sac must stay quiet."""
    done = subprocess.run([sys.executable, "-c", "import envs, lt_sac.train, lt_sac.evaluate"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and "warp" not in done.stderr, (done.stdout, done.stderr)


def test_docstrings_cite_files_a_clone_contains():
    """No module points outside the repository (``../shared/...`` exists beside the project's
    working folder, not in a clone)."""
    cited = [f"{p.relative_to(REPO)}" for p in module_files().values() if "../shared" in p.read_text()]
    assert not cited, cited
