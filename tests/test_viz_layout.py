"""What a pilot sees: overlays at the output resolution, one label block per box, never overlapping.

The result is computed on a 320x180 processing frame; the annotated frame is rendered at that
size and at the source's 1280x720 (and on a 240-pixel-wide drone clip), and the tests check
the placed label rectangles the way a person looks at the video: inside the frame, not on top
of each other, not over the HUD or the FOE, and text that grows with the frame.
"""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from flowavoid.types import Command, CommandLabel, Detections, EgoMotion, Frame, Threat, Track
from flowavoid.viz import Annotator, format_bearing, format_ttc
from flowavoid.viz.labels import Label, layout_labels, rects_intersect

PW, PH = 320, 180  # processing size the result's coordinates refer to


def _crowded_result(n: int = 6) -> SimpleNamespace:
    """``n`` tracks in a tight cluster (labels must spread), each with a threat and a detection."""
    boxes = np.array([[120 + 14 * i, 70 + 6 * (i % 3), 150 + 14 * i, 100 + 6 * (i % 3)] for i in range(n)],
                     np.float32)
    masks = np.zeros((n, PH, PW), bool)
    for i, (x0, y0, x1, y1) in enumerate(boxes.astype(int)):
        masks[i, y0:y1, x0:x1] = True
    detections = Detections(boxes, np.full(n, 0.8, np.float32), masks, kinds=("moving",) * n)
    extra = Detections(np.vstack([boxes, [[10, 150, 30, 170]]]).astype(np.float32),
                       np.full(n + 1, 0.8, np.float32), None, kinds=("moving",) * (n + 1))
    tracks = tuple(Track(10 + i, boxes[i], np.zeros(2, np.float32), ttc_s=2.0 + i, confirmed=True,
                         trail=((float(boxes[i, 0]), 170.0), (float(boxes[i, 0]) + 5, 120.0)), detection_index=i)
                   for i in range(n))
    threats = tuple(Threat(bearing_deg=-20.0 + 7 * i, elevation_deg=0.0, ttc_s=2.0 + i, in_corridor=i % 2 == 0,
                           confidence=0.9, track_id=10 + i, box=tuple(float(v) for v in boxes[i])) for i in range(n))
    command = Command(forward_mps=0.3, lateral_mps=-0.4, label=CommandLabel.LEFT, reason="obstacle ahead right")
    ego = EgoMotion(model="homography", matrix=np.eye(3), foe=(160.0, 90.0), valid=True)
    frame = Frame(np.zeros((PH, PW, 3), np.uint8))
    return SimpleNamespace(frame=frame, detections=extra if n else detections, tracks=tracks, threats=threats,
                           command=command, ego=ego)


def _render(width: int, height: int, result: SimpleNamespace) -> tuple[np.ndarray, Annotator]:
    annotator = Annotator(layers=("detections", "tracks", "threats", "foe", "command"))
    image = np.full((height, width, 3), 90, np.uint8)
    return annotator.annotate(image, result), annotator


@pytest.mark.parametrize(("width", "height"), [(PW, PH), (1280, 720), (240, 135)])
def test_label_blocks_stay_inside_and_never_overlap(width, height):
    result = _crowded_result()
    out, annotator = _render(width, height, result)
    assert out.shape == (height, width, 3)
    placed = annotator.last_labels
    # one block per box: the 6 tracks (each with its threat and detection merged) + 1 lone detection
    assert len(placed) == 7
    for p in placed:
        x0, y0, x1, y1 = p.rect
        assert 0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height, p.rect
    for a, b in itertools.combinations(placed, 2):
        assert not rects_intersect(a.rect, b.rect), (a.label.lines, a.rect, b.label.lines, b.rect)
    for p in placed:
        for clear in annotator.last_keep_clear:
            assert not rects_intersect(p.rect, clear), (p.label.lines, p.rect, clear)


def test_one_block_per_track_holds_id_bearing_and_ttc():
    result = _crowded_result(3)
    _, annotator = _render(PW, PH, result)
    by_first = {p.label.lines[0]: p.label.lines for p in annotator.last_labels}
    assert by_first["#10 moving"] == ("#10 moving", f"{format_bearing(-20.0)} {format_ttc(2.0)}")
    assert by_first["#12 moving"] == ("#12 moving", "-6 deg TTC 4.0 s")
    # the track's detection is not labelled again; the lone one is
    assert sum(lines == ("moving 0.80",) for lines in by_first.values()) == 1


def test_overlays_are_drawn_at_the_output_resolution():
    result = _crowded_result(1)
    small, a_small = _render(PW, PH, result)
    big, a_big = _render(1280, 720, result)
    # the box is scaled to the output: its edge colour lands at 4x the processing coordinates
    track_box = result.tracks[0].box * 4
    edge_y = int(track_box[1])
    row = big[edge_y, int(track_box[0]) + 5: int(track_box[2]) - 5]
    assert (np.abs(row.astype(int) - 90).sum(axis=1) > 0).mean() > 0.9
    # text sized to the frame: the label block grows with the output (not a 320-px HUD stretched)
    def height_of(a):
        x0, y0, x1, y1 = next(p.rect for p in a.last_labels if p.label.lines[0].startswith("#10"))
        return y1 - y0
    assert height_of(a_big) >= 2.0 * height_of(a_small)
    hud_small = a_small.last_keep_clear[-1]
    hud_big = a_big.last_keep_clear[-1]
    # the HUD covers about the same share of the frame at both sizes, and under half its height
    share = [(r[3] - r[1]) / h for r, h in ((hud_small, PH), (hud_big, 720))]
    assert max(share) < 0.5 and abs(share[0] - share[1]) < 0.15


def test_unknown_ttc_reads_dash_everywhere():
    assert format_ttc(float("inf")) == "TTC -" and format_ttc(None) == "TTC -" and format_ttc(-1.0) == "TTC -"
    assert format_bearing(float("nan")) == "- deg"
    result = _crowded_result(1)
    result.tracks = (Track(5, np.array([100, 60, 140, 100], np.float32), np.zeros(2, np.float32),
                           ttc_s=float("inf"), confirmed=True),)
    result.threats = ()
    _, annotator = _render(PW, PH, result)
    lines = next(p.label.lines for p in annotator.last_labels if p.label.lines[0].startswith("#5"))
    assert lines == ("#5 moving", "TTC -") and not any("inf" in t for t in lines)


def test_layout_on_a_frame_too_small_for_all_labels_stays_inside():
    labels = [Label(("#1 moving", "+3 deg TTC 1.0 s"), (255, 255, 255), (10, 10, 20, 20))] * 30
    placed = layout_labels(labels, (120, 60))
    assert len(placed) == 30
    for p in placed:
        assert 0 <= p.rect[0] < p.rect[2] <= 120 and 0 <= p.rect[1] < p.rect[3] <= 60


def test_signed_numbers_never_read_minus_zero():
    from flowavoid.viz.labels import format_signed

    assert format_signed(-0.001) == "+0.00" and format_signed(-0.4, 0) == "+0" and format_signed(0.305, 2) == "+0.30"
    assert format_bearing(-0.4) == "+0 deg" and format_bearing(-0.6) == "-1 deg"


def test_flow_view_has_a_legend_with_its_scale_and_labels_keep_clear_of_it():
    from flowavoid.testing import translate_flow

    result = _crowded_result(2)
    result.flow = translate_flow(PH, PW, 3.0, 4.0)  # 5 px/frame everywhere
    result.tracks = (Track(3, np.array([280, 150, 318, 178], np.float32), np.zeros(2, np.float32), ttc_s=2.0,
                           confirmed=True),)  # in the bottom-right corner, where the legend goes
    annotator = Annotator(layers=("color", "tracks", "command"))
    plain = Annotator(layers=("color",), legend_px=0).annotate(np.zeros((360, 640, 3), np.uint8), result)
    out = annotator.annotate(np.zeros((360, 640, 3), np.uint8), result)
    legend = annotator.last_keep_clear[0]
    assert legend[2] == 640 and legend[3] == 360 and legend[0] < 640 - 72  # a fifth of 360 px, bottom right
    region = (slice(legend[1], legend[3]), slice(legend[0], legend[2]))
    assert not np.array_equal(out[region], plain[region])  # the wheel and its "rim 5.0 px/f" are drawn
    for p in annotator.last_labels:
        assert not rects_intersect(p.rect, legend), p.rect


def test_foe_text_stays_inside_near_the_right_edge():
    from flowavoid.viz import draw_foe

    out = draw_foe(np.zeros((PH, PW, 3), np.uint8), (310.0, 90.0), radius_px=12)
    cyan = (out[..., 0] > 150) & (out[..., 1] > 150) & (out[..., 2] < 100)
    # the "FOE" text moved to the left of the marker (x < 310 - 12), not cut off at the right edge
    assert cyan[:, : 310 - 14].sum() > 10
