"""EventsWriter / read_events: JSON Lines event logs."""

from __future__ import annotations

import dataclasses
import enum
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flowavoid.errors import ConfigError, FormatError
from flowavoid.io.events import EventsWriter, iter_events, read_events, to_jsonable


class Mode(enum.Enum):
    HOVER = "hover"
    AVOID = 2


class Label(str, enum.Enum):
    LEFT = "left"


@dataclasses.dataclass
class WithToJson:
    speed_mps: float

    def to_json(self):
        return {"speed_mps": self.speed_mps, "kind": "custom"}


@dataclasses.dataclass
class Plain:
    bearing_deg: float
    ids: np.ndarray


def test_round_trip_with_conversions(tmp_path):
    path = tmp_path / "events.jsonl"
    records = [
        {"t_s": np.float32(0.5), "frame": np.int64(3), "ok": np.bool_(True), "mode": Mode.HOVER},
        {"mode": Mode.AVOID, "label": Label.LEFT, "box": np.array([1, 2, 3, 4], np.int32),
         "flow": np.array([[0.5, np.nan], [np.inf, -1.0]])},
        {"cmd": WithToJson(1.5), "threat": Plain(-12.5, np.array([7, 8])), "where": Path("/a/b"),
         "ttc_s": float("inf"), "none": None, "nested": {"x": [np.float64(-np.inf), (1, 2)]}},
    ]
    with EventsWriter(path) as events:
        for record in records:
            events.write(record)
    assert events.records_written == 3 and events.closed
    back = read_events(path)
    assert back == [
        {"t_s": 0.5, "frame": 3, "ok": True, "mode": "hover"},
        {"mode": 2, "label": "left", "box": [1, 2, 3, 4], "flow": [[0.5, None], [None, -1.0]]},
        {"cmd": {"speed_mps": 1.5, "kind": "custom"}, "threat": {"bearing_deg": -12.5, "ids": [7, 8]},
         "where": "/a/b", "ttc_s": None, "none": None, "nested": {"x": [None, [1, 2]]}},
    ]
    # Strict JSON: no NaN / Infinity tokens that other readers reject.
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert text.count("\n") == 3 and text.endswith("\n")
    for line in text.splitlines():
        json.loads(line)


def test_every_write_is_flushed(tmp_path):
    path = tmp_path / "live.jsonl"
    events = EventsWriter(path)
    events.write({"n": 1})
    assert read_events(path) == [{"n": 1}]
    events.write({"n": 2})
    assert read_events(path) == [{"n": 1}, {"n": 2}]
    events.close()


def test_whole_lines_survive_the_process_dying(tmp_path):
    path = tmp_path / "crash.jsonl"
    code = (
        "import os, sys\n"
        "from flowavoid.io.events import EventsWriter\n"
        f"w = EventsWriter({str(path)!r})\n"
        "for i in range(5):\n"
        "    w.write({'i': i, 'payload': 'x' * 1000})\n"
        "os._exit(3)\n"  # no close, no interpreter shutdown, no buffer flush
    )
    src = str(Path(__file__).resolve().parents[1] / "src")
    result = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": src}, capture_output=True, text=True)
    assert result.returncode == 3, result.stderr
    assert [r["i"] for r in read_events(path)] == [0, 1, 2, 3, 4]


def test_unserialisable_value_names_the_key_and_writes_nothing(tmp_path):
    path = tmp_path / "bad.jsonl"
    with EventsWriter(path) as events:
        events.write({"ok": 1})
        with pytest.raises(FormatError, match=r"record\.outer\.inner: .*object"):
            events.write({"outer": {"inner": object()}})
        with pytest.raises(FormatError, match="str keys"):
            events.write({("a", "b"): 1})
        with pytest.raises(FormatError, match="dict record"):
            events.write([1, 2])
    assert read_events(path) == [{"ok": 1}]


def test_read_events_names_the_malformed_line(tmp_path):
    path = tmp_path / "broken.jsonl"
    path.write_text('{"a": 1}\n{"a": 2,,}\n{"a": 3}\n')
    with pytest.raises(FormatError, match=r"broken\.jsonl: line 2: not valid JSON"):
        read_events(path)


def test_incomplete_last_line_is_explained(tmp_path):
    path = tmp_path / "cut.jsonl"
    path.write_text('{"a": 1}\n{"a": 2, "b"')
    with pytest.raises(FormatError, match="line 2: .*incomplete"):
        read_events(path)


def test_non_object_line(tmp_path):
    path = tmp_path / "list.jsonl"
    path.write_text('{"a": 1}\n\n[1, 2]\n')
    with pytest.raises(FormatError, match="line 3: expected a JSON object, got list"):
        read_events(path)


def test_blank_lines_skipped_and_crlf_accepted(tmp_path):
    path = tmp_path / "blank.jsonl"
    path.write_bytes(b'{"a": 1}\r\n\r\n   \n{"a": 2}\n')
    assert read_events(path) == [{"a": 1}, {"a": 2}]
    assert next(iter_events(path)) == {"a": 1}


def test_not_utf8(tmp_path):
    path = tmp_path / "latin.jsonl"
    path.write_bytes(b'{"a": 1}\n{"a": "\xe9"}\n')
    with pytest.raises(FormatError, match="line 2: not UTF-8"):
        read_events(path)


def test_missing_file(tmp_path):
    with pytest.raises(FormatError, match="cannot read"):
        read_events(tmp_path / "nope.jsonl")


def test_append_and_overwrite(tmp_path):
    path = tmp_path / "a.jsonl"
    with EventsWriter(path) as events:
        events.write({"n": 1})
    with EventsWriter(path, append=True) as events:
        events.write({"n": 2})
    assert read_events(path) == [{"n": 1}, {"n": 2}]
    with EventsWriter(path) as events:
        events.write({"n": 3})
    assert read_events(path) == [{"n": 3}]


def test_append_after_a_fragment_starts_a_new_line(tmp_path):
    path = tmp_path / "frag.jsonl"
    path.write_text('{"n": 1}\n{"n": 2, "x')
    with EventsWriter(path, append=True, fsync=True) as events:
        events.write({"n": 3})
    lines = path.read_text().splitlines()
    assert lines[1] == '{"n": 2, "x'
    assert json.loads(lines[2]) == {"n": 3}


def test_unicode_is_kept(tmp_path):
    path = tmp_path / "u.jsonl"
    with EventsWriter(path) as events:
        events.write({"note": "Kind läuft → links", "sep": "a\u2028b\nc"})
    assert read_events(path) == [{"note": "Kind läuft → links", "sep": "a\u2028b\nc"}]
    assert len(path.read_bytes().split(b"\n")) == 2


def test_bad_paths_and_closed_writer(tmp_path):
    with pytest.raises(ConfigError, match="existing folder"):
        EventsWriter(tmp_path / "missing" / "e.jsonl")
    with pytest.raises(ConfigError, match="folder"):
        EventsWriter(tmp_path)
    events = EventsWriter(tmp_path / "e.jsonl")
    events.close()
    events.close()
    with pytest.raises(ValueError, match="after close"):
        events.write({"a": 1})


def test_to_jsonable_does_not_modify_input():
    arr = np.array([1.0, np.nan])
    record = {"a": arr, "b": [float("nan")]}
    out = to_jsonable(record)
    assert out == {"a": [1.0, None], "b": [None]}
    assert np.isnan(arr[1]) and np.isnan(record["b"][0])


def test_keys_are_converted():
    assert to_jsonable({1: "a", Mode.HOVER: "b", np.int32(4): "c", Label.LEFT: "d"}) == {
        "1": "a", "hover": "b", "4": "c", "left": "d"}
