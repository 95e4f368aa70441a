"""The linter's rules (``[tool.ruff]`` in pyproject.toml) hold on the package and the tests."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ruff() -> list[str]:
    try:
        import ruff  # noqa: F401 - the pip package ships the binary next to the interpreter
    except ImportError:
        exe = shutil.which("ruff")
        if exe is None:
            pytest.skip("ruff is not installed: pip install -e '.[test]' brings it (the test extra pins it)")
        return [exe]
    return [sys.executable, "-m", "ruff"]


def test_ruff_passes_on_src_and_tests() -> None:
    proc = subprocess.run([*_ruff(), "check", "--no-cache", "--output-format", "concise", "src", "tests"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"ruff found problems:\n{proc.stdout}{proc.stderr}"


def test_the_config_selects_rules() -> None:
    """The lint test cannot pass vacuously: the config selects pyflakes, bugbear and blind excepts."""
    import tomllib

    lint = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["ruff"]["lint"]
    assert {"F", "E", "B", "BLE"} <= set(lint["select"])
    assert "F401" not in lint.get("ignore", []) and "BLE001" not in lint.get("ignore", [])
