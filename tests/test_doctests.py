"""Every ``>>>`` example in the package runs and gives what its docstring says (CI runs them here)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import numpy as np
import pytest

import flowavoid


def _modules() -> list[str]:
    names = [flowavoid.__name__]
    for info in pkgutil.walk_packages(flowavoid.__path__, prefix="flowavoid."):
        if info.name.rsplit(".", 1)[-1] != "__main__":
            names.append(info.name)
    return sorted(names)


MODULES = _modules()
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _tests(name: str) -> list[doctest.DocTest]:
    module = importlib.import_module(name)  # a module that fails to import fails here, by name
    finder = doctest.DocTestFinder(exclude_empty=True)
    return [t for t in finder.find(module, name, globs={"np": np, **vars(module)}) if t.examples]


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name: str) -> None:
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    for test in _tests(name):
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} doctest examples failed in {name}"


def test_the_walk_finds_the_package_and_its_examples() -> None:
    """Not vacuous: the walk sees every stage's package and a fair number of examples."""
    for stage in ("frames", "flow", "egomotion", "detection", "tracking", "avoidance", "vehicles", "io", "cli"):
        assert f"flowavoid.{stage}" in MODULES
    examples = sum(len(t.examples) for name in ("flowavoid.io.util", "flowavoid.io.paths", "flowavoid.cli.common")
                   for t in _tests(name))
    assert examples >= 6
