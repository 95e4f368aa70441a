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


def _measured_block(text: str) -> str:
    m = re.search(r"<!-- measured:start.*?-->.*?<!-- measured:end -->", text, re.S)
    assert m, "README.md has no measured:start / measured:end block"
    return m.group(0)


def _load_report():
    import importlib.util

    spec = importlib.util.spec_from_file_location("_readme_report", ROOT / "benchmarks" / "make_report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_readme_measured_tables_are_exactly_what_the_results_give():
    """The README's Measured tables are generated from benchmarks/results by make_report.py."""
    report = _load_report()
    expected = report.readme_block(report.load_results(ROOT / "benchmarks" / "results"))
    assert _measured_block((ROOT / "README.md").read_text()) == expected, \
        "README.md's measured tables differ from benchmarks/results: run python benchmarks/make_report.py"


def _json_numbers(value, out):
    if isinstance(value, dict):
        for v in value.values():
            _json_numbers(v, out)
    elif isinstance(value, list):
        for v in value:
            _json_numbers(v, out)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        out.append(float(value))
    return out


def test_every_number_in_the_measured_tables_is_in_a_results_file():
    """No figure of the README's tables is typed in: each cell number is a results value (or 100 x one)."""
    import json

    numbers = []
    for path in sorted((ROOT / "benchmarks" / "results").glob("*.json")):
        _json_numbers(json.loads(path.read_text()), numbers)
    block = _measured_block((ROOT / "README.md").read_text())
    rows = [line for line in block.splitlines() if line.startswith("| ") and not line.startswith("| what")
            and not line.startswith("| flow backend")]
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")][1:]  # the first column is the label
        for cell in cells:
            for token in re.findall(r"(?<![\w.])\d+(?:\.\d+)?", cell):
                digits = len(token.split(".")[1]) if "." in token else 0
                want = float(token)
                ok = any(abs(round(v, digits) - want) < 1e-9 or abs(round(100 * v, digits) - want) < 1e-9
                         for v in numbers)
                assert ok, f"README number {token} in {row!r} is in no results file"
