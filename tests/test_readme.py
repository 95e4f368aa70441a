"""The README's two commands are exactly what CI runs."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _readme_command(marker: str) -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(rf"<!-- ci:{marker} -->\s*```bash\n(.+?)\n```", text, re.S)
    assert m, f"README.md has no ci:{marker} block"
    return m.group(1).strip()


def test_ci_runs_the_readme_commands_verbatim():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for marker in ("install", "test"):
        assert _readme_command(marker) in ci, f"README {marker} command is not a line of .ci/run"
