"""House rules that hold for the whole package, checked on its source (issue 15).

* no import cycles between the package's modules (imports inside functions count too: a lazy
  import is still a dependency, and two modules that need each other are one module split badly);
* no module imports another module's private (``_x``) names, nor a private module from outside
  its own package;
* no function longer than :data:`MAX_FUNCTION_LINES` lines (a ratchet: the offenders named in
  :data:`KNOWN_LONG_FUNCTIONS` are being split by their owners; no other may join them).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "flowavoid"
MAX_FUNCTION_LINES = 80

#: ``module:qualified.name`` -> lines, of the functions over the limit when the check landed
#: (their owners are splitting them; remove an entry when its function is split). Any other
#: function over the limit fails the test.
KNOWN_LONG_FUNCTIONS: dict[str, int] = {
}


#: Cycles being untangled by their owners (remove an entry when it is gone); any other fails.
KNOWN_CYCLES: list[frozenset[str]] = []


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources() -> dict[str, ast.Module]:
    return {_module_name(p): ast.parse(p.read_text(encoding="utf-8"), str(p))
            for p in sorted((SRC / PACKAGE).rglob("*.py"))}


SOURCES = _sources()


def _is_package(name: str) -> bool:
    return (SRC / Path(*name.split(".")) / "__init__.py").is_file()


def _absolute(module: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if _is_package(module) else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str, tree: ast.Module) -> Iterator[tuple[str, str | None, int]]:
    """``(imported module, imported name or None, line)`` for every import in ``tree``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None, node.lineno
        elif isinstance(node, ast.ImportFrom):
            target = _absolute(module, node)
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in SOURCES:  # `from pkg import submodule`
                    yield sub, None, node.lineno
                else:
                    yield target, alias.name, node.lineno


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in SOURCES}
    for module, tree in SOURCES.items():
        for target, _, _ in _imports(module, tree):
            if target in SOURCES and target != module:
                graph[module].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _edge_lines(graph: dict[str, set[str]], component: list[str]) -> str:
    members = set(component)
    return "; ".join(f"{a} -> {b}" for a in component for b in sorted(graph[a] & members))


def test_no_import_cycles_inside_the_package() -> None:
    graph = _graph()
    cycles = [c for c in _cycles(graph) if frozenset(c) not in KNOWN_CYCLES]
    assert not cycles, "import cycles: " + " | ".join(_edge_lines(graph, c) for c in cycles)


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def _private_imports() -> list[str]:
    found = []
    for module, tree in SOURCES.items():
        for target, name, line in _imports(module, tree):
            if not target.startswith(PACKAGE) or target == module:
                continue
            parts = target.split(".")
            private_at = next((i for i, part in enumerate(parts) if part.startswith("_") and not part.startswith("__")),
                              None)
            # a private module (``viz/_common.py``) is for its own package: siblings may use it
            owner = ".".join(parts[:private_at or 0])
            private_module = private_at is not None and not (module == owner or module.startswith(owner + "."))
            private_name = name is not None and name.startswith("_") and not name.startswith("__")
            if private_module or private_name:
                found.append(f"{module}:{line} imports {target}{'.' + name if name else ''}")
    return found


def test_no_module_imports_another_modules_private_names() -> None:
    found = _private_imports()
    assert not found, "private names imported across modules:\n" + "\n".join(found)


def long_functions(limit: int = MAX_FUNCTION_LINES) -> dict[str, int]:
    """``module:qualified.name`` -> lines, for every function longer than ``limit`` lines
    (from the ``def`` line to its last line, decorators and docstring included)."""
    out: dict[str, int] = {}

    def walk(module: str, node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                qual = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef):
                    length = (child.end_lineno or child.lineno) - child.lineno + 1
                    if length > limit:
                        out[f"{module}:{qual}"] = length
                walk(module, child, qual + ".")
            else:
                walk(module, child, prefix)

    for module, tree in SOURCES.items():
        walk(module, tree, "")
    return out


def test_no_function_is_longer_than_the_limit() -> None:
    found = long_functions()
    new = {k: v for k, v in found.items() if k not in KNOWN_LONG_FUNCTIONS}
    assert not new, "functions over {} lines: {}".format(
        MAX_FUNCTION_LINES, ", ".join(f"{k} ({v})" for k, v in sorted(new.items())))


def test_the_length_check_measures_functions() -> None:
    tree = ast.parse("def f():\n" + "    x = 1\n" * 99 + "\nclass C:\n    def g(self):\n        pass\n")
    SOURCES["_probe"] = tree
    try:
        assert long_functions().get("_probe:f") == 100
        assert "_probe:C.g" not in long_functions()
    finally:
        del SOURCES["_probe"]


@pytest.mark.parametrize("rule", ["cycles", "private"])
def test_the_checks_see_the_whole_package(rule: str) -> None:
    assert len(SOURCES) > 50 and "flowavoid.io.datasets" in SOURCES and "flowavoid.cli.app" in SOURCES
    graph = _graph()
    assert "flowavoid.io.base" in graph["flowavoid.io.datasets"]  # edges are found


# --- nothing unused in the packaging ----------------------------------------------------------

ROOT = SRC.parent
#: distribution name -> the module it provides, where they differ
IMPORT_NAMES = {"opencv-contrib-python-headless": "cv2", "av": "av", "pillow": "PIL", "pymavlink": "pymavlink",
                "rerun-sdk": "rerun", "rosbags": "rosbags", "scikit-learn": "sklearn", "pyyaml": "yaml"}
#: package-data patterns for files still to land (none now).
PENDING_PACKAGE_DATA: frozenset[str] = frozenset()


def _pyproject() -> dict:
    import tomllib

    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def _dist_name(requirement: str) -> str:
    import re

    return re.split(r"[<>=!~\[; ]", requirement.strip(), maxsplit=1)[0].lower()


def _imported_top_levels() -> set[str]:
    names: set[str] = set()
    for module, tree in SOURCES.items():
        for target, _, _ in _imports(module, tree):
            names.add(target.split(".")[0])
    return names


def test_every_dependency_is_imported_by_the_package() -> None:
    project = _pyproject()["project"]
    imported = _imported_top_levels()
    unused = [r for r in project["dependencies"]
              if IMPORT_NAMES.get(_dist_name(r), _dist_name(r).replace("-", "_")) not in imported]
    assert not unused, f"dependencies no module imports: {unused}"


def test_every_extra_has_code_that_uses_it() -> None:
    """Each extra's packages are imported somewhere (the package, the benchmarks or the tests)."""
    extras = _pyproject()["project"]["optional-dependencies"]
    used = set(_imported_top_levels())
    for folder in ("benchmarks", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            used |= {t.split(".")[0] for t, _, _ in _imports(path.stem, tree)}
    used |= {"pytest", "ruff"}  # the test runner and the linter are run, not imported
    if "torch" in used:
        used.add("onnx")  # torch.onnx.export needs the onnx package without importing it by name
    for extra, requirements in extras.items():
        missing = [r for r in requirements if IMPORT_NAMES.get(_dist_name(r), _dist_name(r).replace("-", "_")) not in used]
        assert not missing, f"extra {extra!r}: nothing imports {missing}"


def test_every_package_data_pattern_matches_a_file() -> None:
    patterns = _pyproject()["tool"]["setuptools"]["package-data"][PACKAGE]
    empty = [p for p in patterns if not list((SRC / PACKAGE).glob(p)) and p not in PENDING_PACKAGE_DATA]
    assert not empty, f"package-data patterns that match no file: {empty}"


def test_every_data_file_of_the_package_is_installed() -> None:
    """A file the package reads at run time (presets, weights, the page) must be in package-data, or a
    non-editable install (``pip install .``, as CI and users do) would run without it."""
    patterns = _pyproject()["tool"]["setuptools"]["package-data"][PACKAGE]
    root = SRC / PACKAGE
    covered = {path for p in patterns for path in root.glob(p)}
    data = [path for path in root.rglob("*") if path.is_file() and path.suffix not in (".py", ".pyc")
            and "__pycache__" not in path.parts]
    missing = sorted(str(path.relative_to(root)) for path in data if path not in covered)
    assert data and not missing, f"files of the package that pip install would leave out: {missing}"
