"""Speed of every flow backend: median milliseconds per frame pair, on one thread.

Frames are real (the Middlebury and MPI-Sintel pairs of the data folder, resized to each
size); without the data folder a synthetic texture shifted by a known amount stands in, and
the output says so.  Each backend is built once per size, warmed up, then timed on
``--repeats`` pairs with :func:`time.perf_counter` around ``compute(prev, next)`` (BGR arrays,
so each backend's own conversion is included).  OpenCV runs on one thread
(``cv2.setNumThreads(1)``), the budget of a small drone's companion computer; the ratio to
``farneback`` (the study's method), measured in the same run, is the number to compare
across machines.

Usage::

    python benchmarks/bench_flow_speed.py --sizes 320x240,640x480 --repeats 20 --json flow_speed.json
    python benchmarks/bench_flow_speed.py --backends dis_fast,farneback --skip tvl1@640x480

The data folder is ``$FLOWAVOID_DATA``, else ``<repo>/../shared/data``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
BASELINE = "farneback"
MIDDLEBURY_SEQUENCES = ("Dimetrodon", "Grove2", "Hydrangea", "RubberWhale")
SINTEL_FRAMES = ("frame_0001.png", "frame_0002.png", "frame_0003.png", "frame_0004.png")


def data_dir() -> Path:
    env = os.environ.get("FLOWAVOID_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)`` (width, height)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a size like 640x480, got {text!r}") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"expected at least 8x8, got {text!r}")
    return w, h


def _read(path: Path) -> np.ndarray | None:
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None


def load_real_pairs(root: Path) -> tuple[list[tuple[np.ndarray, np.ndarray]], str]:
    """Consecutive BGR frame pairs from Middlebury and Sintel (clean); empty when absent."""
    pairs: list[tuple[np.ndarray, np.ndarray]] = []
    names: list[str] = []
    for seq in MIDDLEBURY_SEQUENCES:
        a = _read(root / "middlebury" / seq / "frame10.png")
        b = _read(root / "middlebury" / seq / "frame11.png")
        if a is not None and b is not None:
            pairs.append((a, b))
            names.append(f"middlebury/{seq}")
    sintel = [_read(root / "sintel" / "clean" / "alley_1" / f) for f in SINTEL_FRAMES]
    for a, b in zip(sintel, sintel[1:]):
        if a is not None and b is not None:
            pairs.append((a, b))
    if any(img is not None for img in sintel):
        names.append("sintel/clean/alley_1")
    return pairs, ", ".join(names)


def synthetic_pairs(n: int = 4) -> list[tuple[np.ndarray, np.ndarray]]:
    from flowavoid.testing import shift_image, textured_image

    out = []
    for seed in range(n):
        a = textured_image(480, 640, seed=seed)
        out.append((a, shift_image(a, 2.5 + seed * 0.5, -1.5)))
    return out


def resize_pairs(pairs: list[tuple[np.ndarray, np.ndarray]], size: tuple[int, int]) -> list[tuple[np.ndarray, np.ndarray]]:
    import cv2

    return [(cv2.resize(a, size, interpolation=cv2.INTER_AREA), cv2.resize(b, size, interpolation=cv2.INTER_AREA))
            for a, b in pairs]


def machine_info() -> dict[str, object]:
    import cv2

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu, "logical_cpus": os.cpu_count(), "platform": platform.platform(),
        "python": platform.python_version(), "opencv": cv2.__version__, "opencv_threads": cv2.getNumThreads(),
    }


def time_backend(name: str, pairs: list[tuple[np.ndarray, np.ndarray]], repeats: int, warmup: int) -> list[float]:
    from flowavoid.flow.base import FLOW_BACKENDS

    backend = FLOW_BACKENDS.create(name)
    for i in range(warmup):
        a, b = pairs[i % len(pairs)]
        backend.compute(a, b)
    times_ms = []
    for i in range(repeats):
        a, b = pairs[i % len(pairs)]
        t0 = time.perf_counter()
        backend.compute(a, b)
        times_ms.append((time.perf_counter() - t0) * 1000.0)
    return times_ms


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(REPO_ROOT / "src"))
    import cv2

    from flowavoid.errors import UnknownNameError
    from flowavoid.flow.base import FLOW_BACKENDS

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="320x240,640x480", help="comma-separated WxH sizes (default %(default)s)")
    parser.add_argument("--repeats", type=int, default=20, help="timed pairs per backend and size (default %(default)s)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed pairs first (default %(default)s)")
    parser.add_argument("--backends", default="", help="comma-separated names (default: every registered backend)")
    parser.add_argument("--skip", default="", help="comma-separated NAME@WxH pairs not to run, e.g. tvl1@640x480")
    parser.add_argument("--json", type=Path, default=None, help="write the results to this JSON file")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.warmup < 0:
        parser.error("--repeats must be >= 1 and --warmup >= 0")
    sizes = [parse_size(s) for s in args.sizes.split(",") if s.strip()]
    names = [n.strip() for n in args.backends.split(",") if n.strip()] or FLOW_BACKENDS.names()
    try:
        names = [FLOW_BACKENDS.resolve(n) for n in names]
    except UnknownNameError as exc:
        parser.error(str(exc))
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}

    cv2.setNumThreads(1)
    pairs, source = load_real_pairs(data_dir())
    if not pairs:
        pairs, source = synthetic_pairs(), f"synthetic texture (no data folder at {data_dir()})"
    print(f"frames: {source} ({len(pairs)} pairs); OpenCV {cv2.__version__} on {cv2.getNumThreads()} thread(s)")

    rows: list[dict[str, object]] = []
    for w, h in sizes:
        size_pairs = resize_pairs(pairs, (w, h))
        for name in names:
            size_name = f"{w}x{h}"
            if f"{name}@{size_name}" in skip:
                continue
            times = time_backend(name, size_pairs, args.repeats, args.warmup)
            rows.append({
                "backend": name, "size": size_name, "ms_median": round(statistics.median(times), 3),
                "ms_p90": round(float(np.percentile(times, 90)), 3), "repeats": len(times),
                "reference_only": bool(FLOW_BACKENDS.get(name).reference_only),
            })
            print(f"  {name:14s} {size_name:>9s}  {rows[-1]['ms_median']:9.2f} ms", flush=True)

    baseline = {r["size"]: r["ms_median"] for r in rows if r["backend"] == BASELINE}
    for r in rows:
        base = baseline.get(r["size"])
        r[f"x_{BASELINE}"] = round(r["ms_median"] / base, 3) if base else None

    print()
    header = f"{'backend':14s} {'size':>9s} {'ms median':>10s} {'ms p90':>9s} {'x ' + BASELINE:>12s} {'repeats':>8s}"
    print(header)
    print("-" * len(header))
    for r in rows:
        ratio = r[f"x_{BASELINE}"]
        flag = "  (reference only)" if r["reference_only"] else ""
        print(f"{r['backend']:14s} {r['size']:>9s} {r['ms_median']:10.2f} {r['ms_p90']:9.2f} "
              f"{'-' if ratio is None else f'{ratio:.2f}':>12s} {r['repeats']:8d}{flag}")

    if args.json:
        result = {
            "rows": rows, "machine": machine_info(),
            "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
            "frames": source, "threads": 1, "baseline": BASELINE, "warmup": args.warmup,
            "command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
