"""Fuzz suite: the command line and every reader on a few hundred malformed inputs (issue 13).

Each area runs ``tests/fuzz_driver.py`` in a subprocess under a memory limit
(``resource.setrlimit(RLIMIT_AS)``) and a wall-clock limit. The suite fails on any case that
ends in a traceback (an exception that is not the package's own error, or a CLI exit that is
not status 2 with one ``error:`` line), a hang (a case past its time limit, or the process
killed by the parent's timeout) or a crash (the process died: a signal or the memory limit).
Deterministic: fixed seeds, fixed counts.

Run ``python tests/test_fuzz.py`` for the table of inputs tried / clean / tracebacks / hangs /
crashes per area.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

DRIVER = Path(__file__).with_name("fuzz_driver.py")
ROOT = Path(__file__).resolve().parents[1]
#: area -> cases (a few hundred in all, about a minute on a loaded 2-core machine).
COUNTS = {"cli": 150, "images": 80, "flow_files": 50, "video": 50, "datasets": 60, "events": 30}
SEED = 13
MEMORY_LIMIT_BYTES = 6 << 30  # address space: the package's imports map ~2 GB; a bomb would need far more
CASE_TIMEOUT_S = 15.0
AREA_TIMEOUT_S = 240.0


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))


def run_area(area: str, count: int, work: Path, *, seed: int = SEED,
             case_timeout_s: float = CASE_TIMEOUT_S) -> list[dict[str, Any]]:
    """Every case's record; a process that dies or stalls marks its case and restarts after it."""
    records: dict[int, dict[str, Any]] = {}
    start, deadline = 0, time.monotonic() + AREA_TIMEOUT_S
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
           "OPENCV_LOG_LEVEL": "SILENT", "OMP_NUM_THREADS": "1"}
    while start < count and time.monotonic() < deadline:
        cmd = [sys.executable, str(DRIVER), area, "--seed", str(seed), "--count", str(count), "--start", str(start),
               "--work", str(work / area), "--case-timeout", str(case_timeout_s)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                preexec_fn=_limit_memory, env=env, cwd=work)
        try:
            out, _ = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
            killed = False
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            killed = True
        current = start
        for line in out.splitlines():
            item = json.loads(line)
            if "starting" in item:
                current = item["starting"]
            else:
                records[item["index"]] = item
        if current in records or proc.returncode == 0:
            start = max(records, default=start - 1) + 1
            continue
        status = "hang" if killed else "crash"
        records[current] = {"area": area, "index": current, "case": "?", "status": status,
                            "error": f"process {'killed after timeout' if killed else f'died (status {proc.returncode})'}"}
        start = current + 1
    return [records[i] for i in sorted(records)]


def summarise(records: list[dict[str, Any]]) -> dict[str, int]:
    out = {"tried": len(records), "clean": 0, "traceback": 0, "hang": 0, "crash": 0}
    for r in records:
        out[r["status"]] += 1
    return out


@pytest.mark.slow
@pytest.mark.parametrize("area", sorted(COUNTS))
def test_fuzz_area(area: str, tmp_path: Path) -> None:
    records = run_area(area, COUNTS[area], tmp_path)
    assert len(records) == COUNTS[area], f"{area}: only {len(records)} of {COUNTS[area]} cases ran"
    bad = [r for r in records if r["status"] != "clean"]
    assert not bad, f"{area}: {summarise(records)}; first failures:\n" + "\n".join(json.dumps(r)[:600] for r in bad[:5])


def test_the_harness_sees_hangs_memory_blowups_crashes_and_tracebacks(tmp_path: Path) -> None:
    """Not vacuous: the self-test cases hang, exceed the memory limit, die and raise."""
    records = run_area("selftest", 4, tmp_path, case_timeout_s=0.5)
    assert [r["status"] for r in records] == ["hang", "crash", "crash", "traceback"], records
    assert records[1]["error"] == "MemoryError" and "IndexError" in records[3]["error"]


def test_a_usage_error_is_clean_and_a_traceback_is_not() -> None:
    sys.path.insert(0, str(DRIVER.parent))
    try:
        import fuzz_driver
    finally:
        sys.path.remove(str(DRIVER.parent))
    assert fuzz_driver._cli(["run"])["ok"]  # status 2 and one error line
    assert fuzz_driver._reader(lambda: 1)["ok"]


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for area, count in COUNTS.items():
            t0 = time.monotonic()
            recs = run_area(area, count, Path(tmp))
            rows.append((area, summarise(recs), time.monotonic() - t0))
            for r in recs:
                if r["status"] != "clean":
                    print(json.dumps(r)[:600])
        print("| area | inputs tried | clean errors/results | tracebacks | hangs | crashes | seconds |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for area, s, sec in rows:
            print(f"| {area} | {s['tried']} | {s['clean']} | {s['traceback']} | {s['hang']} | {s['crash']} | {sec:.0f} |")
