"""The ground-station page shows what the video shows, in the same words (headless Chromium)."""

from __future__ import annotations

import base64
from types import SimpleNamespace

import numpy as np

from flowavoid.groundstation import GroundStation
from flowavoid.types import Command, CommandLabel, Frame, Threat, Track
from flowavoid.viz import Annotator
from test_groundstation import _wait, chromium  # noqa: F401 - the fixture

W, H = 640, 360


def _scene():
    tracks = (Track(4, np.array([100, 120, 180, 200], np.float32), np.zeros(2, np.float32), ttc_s=1.83,
                    confirmed=True),
              Track(9, np.array([400, 100, 460, 170], np.float32), np.zeros(2, np.float32), ttc_s=float("inf"),
                    confirmed=True))
    threats = (Threat(bearing_deg=14.4, elevation_deg=-3.6, ttc_s=1.83, in_corridor=True, confidence=0.9, track_id=4,
                      box=(100.0, 120.0, 180.0, 200.0)),
               Threat(bearing_deg=-21.0, elevation_deg=2.0, ttc_s=float("inf"), in_corridor=False, confidence=0.5,
                      track_id=9, box=(400.0, 100.0, 460.0, 170.0)))
    command = Command(forward_mps=0.3, lateral_mps=-0.45, yaw_rate_dps=-12.0, label=CommandLabel.LEFT,
                      reason="obstacle ahead right")
    return SimpleNamespace(frame=Frame(np.zeros((H, W, 3), np.uint8)), tracks=tracks, threats=threats,
                           command=command)


def test_page_table_reads_like_the_video_labels(chromium):  # noqa: F811 - the fixture
    result = _scene()
    annotator = Annotator(layers=("tracks", "threats", "command"))
    image = annotator.annotate(np.full((H, W, 3), 80, np.uint8), result)
    video = {p.label.lines[0].split()[0]: p.label.lines[1] for p in annotator.last_labels}
    assert video == {"#4": "+14 deg TTC 1.8 s", "#9": "-21 deg TTC -"}

    state = {"flight": {"status": "flying", "vehicle": "dryrun", "armed": False, "step": 3, "t_s": 0.2},
             "frame": {"index": 7, "age_s": 0.03}, "command": result.command.to_json(),
             "supervisor": {"state": "ok"}, "threats": [t.to_json() for t in result.threats],
             "telemetry": {}, "estop": {"triggered": False}}
    with GroundStation(port=0) as gs:
        gs.publish(image=image, state=state)
        chromium.call("Page.enable")
        chromium.call("Emulation.setDeviceMetricsOverride", width=1280, height=900, deviceScaleFactor=1,
                      mobile=False)
        chromium.call("Page.navigate", url=gs.url)
        rows = ("Array.from(document.querySelectorAll('#threats tbody tr')).map(r => "
                "Array.from(r.cells).map(c => c.textContent))")
        table = _wait(lambda: chromium.evaluate(rows), 10.0, "the threat table")
        _wait(lambda: chromium.evaluate("document.getElementById('view').naturalWidth") > 0, 10.0, "the picture")
        # the same id, bearing and TTC text as the video's label block, '-' for unknown (never inf)
        page = {row[0]: f"{row[1]} {row[3]}" for row in table}
        assert page == video
        assert not any("inf" in cell for row in table for cell in row)
        velocity = chromium.evaluate("document.getElementById('velocity').textContent")
        assert velocity == "fwd +0.30 lat -0.45 vert +0.00 m/s, yaw -12.0 dps"
        assert "armed" not in chromium.evaluate("document.getElementById('estop-status').textContent")
        # the picture is the annotated video frame, at its own resolution
        assert chromium.evaluate("document.getElementById('view').naturalWidth") == W
        shot = chromium.call("Page.captureScreenshot", format="png")
    import cv2

    png = cv2.imdecode(np.frombuffer(base64.b64decode(shot["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert png is not None and png.shape[1] == 1280 and png.shape[0] >= 600
    # the screenshot shows the annotated view: a large area of the frame's grey (80) background
    assert (np.abs(png.astype(int) - 80).max(axis=2) <= 6).sum() > 150_000
