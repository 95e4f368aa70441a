"""Fuzz driver: runs one area's cases in this process and prints one JSON line per case.

Run by ``tests/test_fuzz.py`` in a subprocess with a memory limit (``resource.setrlimit``) and a
wall-clock timeout, or by hand::

    python tests/fuzz_driver.py cli --seed 0 --count 80 --start 0 --work /tmp/fuzz

Every case is deterministic from ``(area, seed, index)``. A case is *clean* when it ends in
one of the outcomes its area allows: for the command line, exit status 0 or 2 with, for 2,
exactly one ``error:`` line on stderr (the last) and no traceback; for a reader, a result or
one of the package's errors (or an ``OSError``). Anything else is a *traceback*; a case that
runs past ``--case-timeout`` is a *hang* (SIGALRM); the parent records a *crash* when this
process dies (a signal, or the memory limit) and restarts it after the case.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import signal
import struct
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

# --------------------------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------------------------

BAD_NUMBERS = ["inf", "-inf", "nan", "1e308", "-1", "0", "1e20", "99999999999999999999", "0x10", "1_0", "", " ",
               "3.5e", "--", "\u00e9", "1" * 200]
BAD_STRINGS = ["", " ", "\x00", "../../etc/passwd", "\u202e\u00e9\u4e2d", "a" * 5000, "x" * 200_000, "[" * 3000,
               "{" * 50, "'", '"', "\\", "$(id)", "%s%n", "\ud800".encode("utf-8", "surrogatepass").decode("utf-8", "replace")]
SET_KEYS = ["flow.name", "flow.params.finest_scale", "flow.params", "flow", "detection.params.k_mad",
            "preprocess.max_width", "camera.hfov_deg", "threat.max_ttc_s", "supervisor.params.max_height_m",
            "planner.name", "tracking.params.min_hits", "name", "nope.nope", "flow.params.nope", "a..b", ".", "",
            "flow.name.x", "x" * 300]
SET_VALUES = ["1", "-1", "1e309", "nan", "inf", "true", "[1, 2]", "{a = 1}", "'s'", '"\\u0000"', "dis_fast",
              "farneback", "[" * 2000 + "]" * 2000, "1" * 100_000, "x" * 100_000, "0x7fffffffffffffff", "1979-05-27",
              "[[[[[[[[[[1]]]]]]]]]]"]


def _png(rng: random.Random, h: int = 24, w: int = 32, channels: int = 3, depth: type = np.uint8) -> bytes:
    import cv2

    nrng = np.random.default_rng(rng.randrange(1 << 30))
    shape = (h, w) if channels == 1 else (h, w, channels)
    image = nrng.integers(0, np.iinfo(depth).max, shape, dtype=depth)
    return bytes(cv2.imencode(".png", image)[1])


def _encoded(rng: random.Random, suffix: str) -> bytes:
    import cv2

    image = np.random.default_rng(rng.randrange(1 << 30)).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    return bytes(cv2.imencode(suffix, image)[1])


def _bomb_png(width: int, height: int) -> bytes:
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\0" * (min(width, 4096) + 1) * 16)  # tiny: the header is what lies
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def mutate(rng: random.Random, data: bytes) -> bytes:
    """One of: bit flips, truncation, a zeroed or random run, a duplicated run, a huge header size."""
    d = bytearray(data)
    kind = rng.randrange(7)
    if kind == 0 and d:
        for _ in range(rng.randint(1, 40)):
            d[rng.randrange(len(d))] ^= 1 << rng.randrange(8)
    elif kind == 1:
        d = d[: rng.randrange(max(1, len(d)))]
    elif kind == 2 and d:
        i = rng.randrange(len(d))
        d[i:i + rng.randint(1, 512)] = bytes(rng.randint(1, 512))
    elif kind == 3 and d:
        i = rng.randrange(len(d))
        d[i:i + 64] = rng.randbytes(64)
    elif kind == 4 and d:
        i = rng.randrange(len(d))
        d[i:i] = d[i:i + rng.randint(1, 2048)] * rng.randint(1, 8)
    elif kind == 5:
        d = bytearray(rng.randbytes(rng.randint(0, 4096)))
    elif len(d) > 24:
        d[16:24] = struct.pack(">II", rng.choice([20000, 1 << 16, 1 << 30, 0]), rng.choice([20000, 1, 1 << 30]))
    return bytes(d)


# --------------------------------------------------------------------------------------------
# areas: each returns a function of (rng, work dir) -> (description, outcome callable)
# --------------------------------------------------------------------------------------------


def _cli(argv: list[str]) -> dict[str, Any]:
    from flowavoid.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    text = err.getvalue()
    lines = [line for line in text.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    ok = ("Traceback" not in text and (code == 0 or (code == 2 and len(errors) == 1 and lines[-1] == errors[0])))
    return {"ok": ok, "code": code, "stderr": text[-400:]}


def _special_paths(work: Path) -> dict[str, Path]:
    work.mkdir(parents=True, exist_ok=True)
    paths = {"dir": work / "a_dir", "fifo": work / "a_fifo", "link": work / "a_link.json", "file": work / "a_file.json"}
    paths["dir"].mkdir(exist_ok=True)
    if not paths["fifo"].exists():
        os.mkfifo(paths["fifo"])
    paths["file"].write_text("{}")
    if not paths["link"].is_symlink():
        paths["link"].symlink_to(paths["file"])
    return paths


def case_cli(rng: random.Random, work: Path, i: int) -> tuple[str, Callable[[], dict[str, Any]]]:
    special = _special_paths(work)
    cfg = work / f"cfg{i}.toml"
    kind = rng.randrange(10)
    if kind <= 2:  # --set keys and values
        sets = [f"{rng.choice(SET_KEYS)}={rng.choice(SET_VALUES)}" for _ in range(rng.randint(1, 3))]
        argv = ["run", "demo", "--max-frames", "1", "--quiet"] + [a for s in sets for a in ("--set", s)]
    elif kind == 3:  # config files: mutated, non-UTF-8, nested
        good = b'base = "default"\n[flow]\nname = "dis_fast"\n[flow.params]\nfinest_scale = 1\n[preprocess]\nmax_width = 320\n'
        choice = rng.randrange(3)
        data = mutate(rng, good) if choice == 0 else (b"x = " + b"[" * 3000 + b"]" * 3000 if choice == 1 else
                                                     good.replace(b"dis_fast", b"d\xe9s"))
        cfg.write_bytes(data)
        argv = ["run", "demo", "--max-frames", "1", "--quiet", "--config", str(rng.choice([cfg, cfg, special["fifo"],
                                                                                            special["dir"]]))]
    elif kind == 4:  # options of run
        option = rng.choice(["--max-width", "--max-frames", "--flow", "--detector", "--egomotion", "--tracker",
                             "--planner", "--pipeline", "--view"])
        argv = ["run", "demo", "--max-frames", "1", "--quiet", option,
                rng.choice(BAD_NUMBERS + BAD_STRINGS[:6] + ["farneback", "none"])]
    elif kind == 5:  # outputs that would destroy data
        target = rng.choice([special["dir"], special["fifo"], special["link"], special["file"], Path("/dev/null")])
        argv = ["run", "demo", "--max-frames", "1", "--quiet", rng.choice(["--out", "--events", "--summary", "--plot"]),
                str(target)]
    elif kind == 6:  # sources
        argv = ["run", rng.choice([str(special["fifo"]), "9" * rng.randint(5, 5000), str(special["dir"]),
                                   str(special["file"]), "sim:nope", "demo:x", "", "\x00"]), "--quiet", "--max-frames", "1"]
    elif kind == 7:  # compare
        argv = ["compare", "demo", "--max-frames", "2", "--quiet", "--out", str(work / f"c{i}.mp4"),
                rng.choice(["--flows", "--max-width", "--colors"]), rng.choice(BAD_NUMBERS + BAD_STRINGS[:8] + ["sparse_lk"])]
    elif kind == 8:  # durations, rates, threads, seeds
        argv = rng.choice([
            ["demo", "--quiet", "--out", str(work / "d"), "--seconds", rng.choice(["inf", "nan", "1e300", "-5", "0", "x"])],
            ["fly", "--no-groundstation", "--max-time", rng.choice(["inf", "nan", "1e300", "-1", "0", "x"])],
            ["fly", "--no-groundstation", "--rate", rng.choice(["inf", "0", "1e9", "nan"])],
            ["bench", "--threads", rng.choice(["100000", "0", "-1", "1e3", "x"])],
            ["sim", "export", "park", "--out", str(work / "e"), "--fps", rng.choice(["0", "inf", "nan", "-1", "1e9"])],
            ["sim", "export", "park", "--out", str(work / "e"), "--seeds", rng.choice(["0-100000000000", "5-1", "-3",
                                                                                     "a", "1,,", "0-" + "9" * 400])],
            ["sim", "run", "park", "--episodes", rng.choice(["0", "-1", "1e12", "x"])],
        ])
    else:  # names and roles
        argv = [rng.choice(["backends", "sim", "eval", "nosuch"]), rng.choice(BAD_STRINGS[:10] + ["all", "flow"])]
    return " ".join(a[:60] for a in argv), lambda: _cli(argv)


def _reader(call: Callable[[], Any]) -> dict[str, Any]:
    from flowavoid.errors import FlowavoidError

    try:
        result = call()
    except (FlowavoidError, OSError) as exc:
        return {"ok": True, "error": f"{type(exc).__name__}: {str(exc)[:200]}"}
    return {"ok": True, "result": type(result).__name__}


def case_images(rng: random.Random, work: Path, i: int) -> tuple[str, Callable[[], dict[str, Any]]]:
    from flowavoid.frames.base import SOURCES
    from flowavoid.io.datasets import read_binary_mask, read_image, read_label_image

    suffix = rng.choice([".png", ".jpg", ".bmp", ".tiff", ".webp", ".ppm"])
    base = _png(rng, channels=rng.choice([1, 3, 4])) if suffix == ".png" else _encoded(rng, suffix)
    choice = rng.randrange(5)
    data = _bomb_png(rng.choice([20000, 65535, 1 << 20]), rng.choice([20000, 65535])) if choice == 0 else mutate(rng, base)
    folder = work / f"img{i}"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"0{suffix}"
    path.write_bytes(data)
    (folder / f"1{suffix}").write_bytes(base)
    reader = rng.choice(["read_image", "read_label_image", "read_binary_mask", "folder"])

    def run() -> Any:
        if reader == "read_image":
            return read_image(path)
        if reader == "read_label_image":
            return read_label_image(path)
        if reader == "read_binary_mask":
            return read_binary_mask(path, (24, 32))
        with SOURCES.create("folder", path=str(folder)) as src:
            return [f.index for f in src]

    return f"{reader} {path.name} ({len(data)} bytes)", lambda: _reader(run)


def case_flow_files(rng: random.Random, work: Path, i: int) -> tuple[str, Callable[[], dict[str, Any]]]:
    from flowavoid.io.flo import read_flo, write_flo
    from flowavoid.io.kitti import read_kitti_flow

    kind = rng.choice(["flo", "kitti"])
    path = work / f"f{i}.{'flo' if kind == 'flo' else 'png'}"
    if kind == "flo":
        write_flo(path, np.random.default_rng(i).normal(size=(12, 16, 2)).astype(np.float32))
        base = path.read_bytes()
        data = mutate(rng, base)
        if rng.random() < 0.3:  # a header that declares a huge field
            data = base[:4] + struct.pack("<ii", rng.choice([65535, 1 << 30, -1]), rng.choice([65535, 1 << 30])) + base[12:]
        path.write_bytes(data)
        return f"read_flo ({len(data)} bytes)", lambda: _reader(lambda: read_flo(path))
    path.write_bytes(mutate(rng, _png(rng, channels=3, depth=np.uint16)))
    return f"read_kitti_flow ({path.stat().st_size} bytes)", lambda: _reader(lambda: read_kitti_flow(path))


_VIDEO_CACHE: dict[str, bytes] = {}


def _video_bytes(suffix: str) -> bytes:
    if suffix not in _VIDEO_CACHE:
        import tempfile

        from flowavoid.io.video import VideoWriter

        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / f"v{suffix}"
            frames = np.random.default_rng(0).integers(0, 255, (8, 48, 64, 3), dtype=np.uint8)
            with VideoWriter(p, fps=10, codec="mjpeg" if suffix == ".avi" else "h264") as w:
                for f in frames:
                    w.write(f)
            _VIDEO_CACHE[suffix] = p.read_bytes()
    return _VIDEO_CACHE[suffix]


def case_video(rng: random.Random, work: Path, i: int) -> tuple[str, Callable[[], dict[str, Any]]]:
    from flowavoid.frames.base import open_source

    suffix = rng.choice([".mp4", ".avi", ".mkv"])
    data = mutate(rng, _video_bytes(suffix))
    path = work / f"v{i}{suffix}"
    path.write_bytes(data)

    def run() -> Any:
        with open_source(str(path)) as src:
            return [f.index for _, f in zip(range(20), src)]

    return f"video {suffix} ({len(data)} bytes)", lambda: _reader(run)


def case_datasets(rng: random.Random, work: Path, i: int) -> tuple[str, Callable[[], dict[str, Any]]]:
    from flowavoid.io.datasets import detect_format, open_flow_dataset, open_mask_dataset

    root = work / f"ds{i}"
    layouts = {
        "middlebury": ["seq/frame10.png", "seq/frame11.png", "seq/flow10.flo"],
        "sintel": ["clean/s/frame_0001.png", "clean/s/frame_0002.png", "flow/s/frame_0001.flo"],
        "kitti": ["image_2/000000_10.png", "image_2/000000_11.png", "flow_occ/000000_10.png"],
        "cdnet": ["s/input/in000001.jpg", "s/groundtruth/gt000001.png", "s/ROI.bmp", "s/temporalROI.txt"],
        "davis": ["JPEGImages/480p/s/00000.jpg", "Annotations/480p/s/00000.png"],
        "folder": ["s/frames/0.png", "s/frames/1.png", "s/masks/0.png", "s/flow/0.flo"],
    }
    layout = rng.choice(sorted(layouts))
    for rel in layouts[layout]:
        if rng.random() < 0.15:
            continue  # a missing file
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        if rel.endswith(".flo"):
            from flowavoid.io.flo import write_flo

            write_flo(p, np.zeros((24, 32, 2), np.float32))
        elif rel.endswith(".txt"):
            p.write_text(rng.choice(["1 1", "5 1", "x y", "", "1", "1 99999999999999999999", "-1 2"]))
        elif rel.startswith("flow_occ"):
            p.write_bytes(_png(rng, channels=3, depth=np.uint16))
        else:
            p.write_bytes(_png(rng, channels=rng.choice([1, 3])) if rel.endswith((".png", ".bmp")) else _encoded(rng, ".jpg"))
        if rng.random() < 0.3:
            p.write_bytes(mutate(rng, p.read_bytes()))
    if rng.random() < 0.1 and root.exists():
        os.mkfifo(root / "stray_fifo.png")  # readers must skip, not block on, special files
    opener = rng.choice(["detect", "flow", "mask"])

    def run() -> Any:
        if opener == "detect":
            return detect_format(root)
        if opener == "flow":
            return [p.name for p in open_flow_dataset(root)]
        return [sum(1 for _ in seq) for seq in open_mask_dataset(root)]

    return f"{opener} on a damaged {layout} layout", lambda: _reader(run)


def case_events(rng: random.Random, work: Path, i: int) -> tuple[str, Callable[[], dict[str, Any]]]:
    from flowavoid.io.events import read_events

    path = work / f"e{i}.jsonl"
    good = b'{"frame": 0, "n_detections": 1}\n{"frame": 1, "n_detections": 0}\n'
    path.write_bytes(rng.choice([mutate(rng, good), b"[" * 100_000, b"\xff\xfe\n", b'{"a": ' * 5000]))
    return f"read_events ({path.stat().st_size} bytes)", lambda: _reader(lambda: read_events(path))


def case_selftest(rng: random.Random, work: Path, i: int) -> tuple[str, Callable[[], dict[str, Any]]]:
    """Case 0 hangs, 1 blows the memory limit, 2 kills the process, 3 raises: the harness must see each."""

    def run() -> dict[str, Any]:
        if i == 0:
            time.sleep(3600)
        elif i == 1:
            return {"ok": True, "size": np.ones(1 << 40, np.uint8).size}
        elif i == 2:
            os.kill(os.getpid(), signal.SIGKILL)
        return {"ok": True, "value": [][i]}

    return f"selftest {i}", run


AREAS: dict[str, Callable[[random.Random, Path, int], tuple[str, Callable[[], dict[str, Any]]]]] = {
    "cli": case_cli, "images": case_images, "flow_files": case_flow_files, "video": case_video,
    "datasets": case_datasets, "events": case_events, "selftest": case_selftest,
}


class CaseTimeout(BaseException):
    """Raised by SIGALRM when a case runs too long (not an Exception: nothing may swallow it)."""


def _alarm(signum: int, frame: object) -> None:
    raise CaseTimeout()


def run_case(area: str, seed: int, index: int, work: Path, timeout_s: float) -> dict[str, Any]:
    rng = random.Random(f"{area}:{seed}:{index}")
    started = time.monotonic()
    what = "?"
    signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        what, call = AREAS[area](rng, work, index)
        record = call()
        status = "clean" if record.pop("ok") else "traceback"
    except CaseTimeout:
        status, record = "hang", {}
    except MemoryError:
        status, record = "crash", {"error": "MemoryError"}
    except BaseException as exc:  # noqa: BLE001 - the point of a fuzz driver: record what escaped
        status, record = "traceback", {"error": "".join(traceback.format_exception_only(type(exc), exc)).strip()[:400],
                                       "where": traceback.format_tb(exc.__traceback__)[-1].strip()[:400]}
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    return {"area": area, "index": index, "case": what, "status": status,
            "seconds": round(time.monotonic() - started, 3), **record}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("area", choices=sorted(AREAS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--count", type=int, default=50)
    parser.add_argument("--start", type=int, default=0)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--case-timeout", type=float, default=10.0)
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    for index in range(args.start, args.count):
        print(json.dumps({"starting": index}), flush=True)
        print(json.dumps(run_case(args.area, args.seed, index, args.work, args.case_timeout)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
