"""A run or flight as MCAP with Foxglove schemas (the ``mcap`` package, the ``mcap`` extra).

JSON-encoded channels that Foxglove opens as they are:

* ``/camera/image`` ``foxglove.CompressedImage`` (JPEG, data base64 as Foxglove's JSON schema says);
* ``/camera/annotations`` ``foxglove.ImageAnnotations``: a box per detection / track (line
  loop), its label (``"#3 TTC 1.8 s"``) and the FOE (a circle);
* ``/flowavoid/command`` the command sent; ``/flowavoid/ttc`` each track's time to contact.

With a scope (an evaluation's sequence name) the topics go under it: ``/bear/camera/image``.

Log time and publish time are the frame's timestamp (nanoseconds).
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

from flowavoid.errors import ConfigError, MissingDependencyError
from flowavoid.logs.base import LoggedFrame, ResultLog

__all__ = ["McapLog", "FOXGLOVE_SCHEMAS"]

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_POINT = {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
#: The Foxglove JSON schemas used (the subset of fields written).
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": {"title": "foxglove.CompressedImage", "type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"}, "format": {"type": "string"}}},
    "foxglove.ImageAnnotations": {"title": "foxglove.ImageAnnotations", "type": "object", "properties": {
        "circles": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "position": _POINT, "diameter": {"type": "number"}, "thickness": {"type": "number"},
            "fill_color": _COLOR, "outline_color": _COLOR}}},
        "points": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "type": {"type": "integer"}, "points": {"type": "array", "items": _POINT},
            "outline_color": _COLOR, "thickness": {"type": "number"}}}},
        "texts": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "position": _POINT, "text": {"type": "string"}, "font_size": {"type": "number"},
            "text_color": _COLOR, "background_color": _COLOR}}}}},
    "flowavoid.Command": {"title": "flowavoid.Command", "type": "object"},
    "flowavoid.TimeToContact": {"title": "flowavoid.TimeToContact", "type": "object", "properties": {
        "timestamp": _TIME, "ttc_s": {"type": "object", "additionalProperties": {"type": "number"}}}},
}
_CHANNELS = {"/camera/image": "foxglove.CompressedImage", "/camera/annotations": "foxglove.ImageAnnotations",
             "/flowavoid/command": "flowavoid.Command", "/flowavoid/ttc": "flowavoid.TimeToContact"}
_LINE_LOOP = 2  # foxglove.PointsAnnotationType


def _mcap_writer() -> Any:
    try:
        from mcap.writer import Writer
    except ImportError:
        raise MissingDependencyError("mcap", "mcap", "--mcap (an MCAP log)") from None
    return Writer


def _stamp(t_s: float) -> dict[str, int]:
    ns = int(round(max(0.0, t_s) * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _rgba(track_id: int) -> dict[str, float]:
    from flowavoid.viz.draw import color_for_id

    b, g, r = color_for_id(track_id) if track_id >= 0 else (0, 140, 255)
    return {"r": r / 255.0, "g": g / 255.0, "b": b / 255.0, "a": 1.0}


def annotations(item: LoggedFrame) -> dict[str, Any]:
    """The ``foxglove.ImageAnnotations`` message of one frame."""
    ts = _stamp(item.timestamp_s)
    points, texts = [], []
    for (x0, y0, x1, y1), label, tid in zip(item.boxes.tolist(), item.labels, item.track_ids):
        color = _rgba(tid)
        points.append({"timestamp": ts, "type": _LINE_LOOP, "thickness": 2.0, "outline_color": color,
                       "points": [{"x": x0, "y": y0}, {"x": x1, "y": y0}, {"x": x1, "y": y1}, {"x": x0, "y": y1}]})
        texts.append({"timestamp": ts, "position": {"x": x0, "y": y1 + 12.0}, "text": label, "font_size": 12.0,
                      "text_color": color, "background_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.5}})
    circles = []
    if item.foe is not None:
        circles.append({"timestamp": ts, "position": {"x": item.foe[0], "y": item.foe[1]}, "diameter": 24.0,
                        "thickness": 2.0, "fill_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0},
                        "outline_color": {"r": 0.0, "g": 1.0, "b": 1.0, "a": 1.0}})
    return {"circles": circles, "points": points, "texts": texts}


class McapLog(ResultLog):
    """Write an MCAP file at ``path`` (JSON messages, Foxglove schemas); JPEG quality ``jpeg_quality``."""

    def __init__(self, path: Path, *, jpeg_quality: int = 85) -> None:
        writer_cls = _mcap_writer()
        if not 1 <= int(jpeg_quality) <= 100:
            raise ConfigError(f"jpeg_quality: expected 1..100, got {jpeg_quality!r}", key="jpeg_quality")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.jpeg_quality = int(jpeg_quality)
        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = writer_cls(self._file)
        self._writer.start(profile="", library="flowavoid")
        self._schema_ids = {name: self._writer.register_schema(name=name, encoding="jsonschema",
                                                               data=json.dumps(schema).encode())
                            for name, schema in FOXGLOVE_SCHEMAS.items()}
        self._channels: dict[str, int] = {}
        self.frames_logged = 0
        self._closed = False

    def _add(self, topic: str, message: dict[str, Any], t_ns: int, scope: str = "") -> None:
        name = f"/{scope}{topic}" if scope else topic
        channel = self._channels.get(name)
        if channel is None:  # registered on first use: one set of topics per scope
            channel = self._writer.register_channel(topic=name, message_encoding="json",
                                                    schema_id=self._schema_ids[_CHANNELS[topic]])
            self._channels[name] = channel
        self._writer.add_message(channel_id=channel, log_time=t_ns, publish_time=t_ns,
                                 data=json.dumps(message).encode(), sequence=self.frames_logged)

    def write(self, item: LoggedFrame) -> None:
        import cv2

        t_ns = int(round(max(0.0, item.timestamp_s) * 1e9))
        ok, jpeg = cv2.imencode(".jpg", item.image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if ok:
            self._add("/camera/image", {"timestamp": _stamp(item.timestamp_s), "frame_id": "camera", "format": "jpeg",
                                        "data": base64.b64encode(jpeg.tobytes()).decode("ascii")}, t_ns, item.scope)
        self._add("/camera/annotations", annotations(item), t_ns, item.scope)
        if item.command is not None:
            self._add("/flowavoid/command", {"timestamp": _stamp(item.timestamp_s), **item.command}, t_ns, item.scope)
        self._add("/flowavoid/ttc", {"timestamp": _stamp(item.timestamp_s),
                                     "ttc_s": {str(k): v for k, v in item.ttc_s.items()}}, t_ns, item.scope)
        self.frames_logged += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()
