import math

import numpy as np
import pytest

from flowavoid.errors import ShapeError
from flowavoid.types import (
    CameraModel, Command, CommandLabel, Detections, EgoMotion, FlowField, Frame, SparseFlow,
)


def test_frame_validates_layout():
    Frame(np.zeros((4, 5, 3), np.uint8), 0.0, 0)
    with pytest.raises(ShapeError, match="3 channels"):
        Frame(np.zeros((4, 5, 4), np.uint8))
    with pytest.raises(ShapeError, match="dtype uint8"):
        Frame(np.zeros((4, 5, 3), np.float32))
    with pytest.raises(ShapeError, match="finite"):
        Frame(np.zeros((4, 5, 3), np.uint8), float("nan"))


def test_frame_gray_and_size():
    img = np.zeros((6, 8, 3), np.uint8)
    img[..., 2] = 255  # pure red in BGR
    f = Frame(img)
    assert f.size == (8, 6)
    assert f.gray.shape == (6, 8)
    assert int(f.gray[0, 0]) == 76  # 0.299 * 255


def test_flow_field_layout_and_magnitude():
    flow = np.zeros((3, 4, 2), np.float32)
    flow[..., 0] = 3.0
    flow[..., 1] = 4.0
    f = FlowField(flow)
    assert f.shape == (3, 4)
    np.testing.assert_allclose(f.magnitude, 5.0)
    with pytest.raises(ShapeError, match=r"\(H, W, 2\)"):
        FlowField(np.zeros((3, 4, 3), np.float32))
    with pytest.raises(ShapeError, match="float32"):
        FlowField(np.zeros((3, 4, 2), np.float64))
    with pytest.raises(ShapeError, match="confidence"):
        FlowField(flow, confidence=np.ones((2, 2), np.float32))


def test_sparse_flow_valid_subset():
    pts = np.array([[0, 0], [1, 1], [2, 2]], np.float32)
    s = SparseFlow(pts, pts + 1, np.array([True, False, True]), np.zeros(3, np.float32))
    v = s.valid()
    assert len(v) == 2
    np.testing.assert_array_equal(v.displacement, 1.0)
    with pytest.raises(ShapeError, match="next_points"):
        SparseFlow(pts, pts[:2], np.ones(3, bool))


def test_detections_parallel_arrays():
    d = Detections(np.array([[0, 0, 2, 3]], np.float32), np.array([0.5], np.float32))
    assert len(d) == 1 and d.kinds == ("moving",)
    assert d[0].area == 12.0  # inclusive corners: 3 x 4 pixels
    m = d.union_mask((5, 5))
    assert m.sum() == 3 * 4  # inclusive box
    with pytest.raises(ShapeError, match="x_max >= x_min"):
        Detections(np.array([[3, 0, 2, 3]], np.float32), np.array([0.5], np.float32))
    with pytest.raises(ShapeError, match="scores"):
        Detections(np.zeros((2, 4), np.float32), np.zeros(1, np.float32))
    assert len(Detections.empty((4, 4)).filter([])) == 0


def test_camera_model_tello_optics():
    cam = CameraModel(320, 240)
    assert cam.fx == pytest.approx(160 / math.tan(math.radians(41.3)))
    assert cam.bearing_deg(319.5) == pytest.approx(41.3, abs=0.2)
    assert cam.bearing_deg(cam.cx) == pytest.approx(0.0)
    assert cam.elevation_deg(0.0) > 0


def test_command_is_validated_and_labelled():
    c = Command(forward_mps=1.0, label="LEFT")
    assert c.label is CommandLabel.LEFT and c.is_motion
    assert not Command.hover().is_motion and not Command.land().is_motion
    with pytest.raises(ShapeError, match="finite"):
        Command(forward_mps=float("inf"))


def test_egomotion_identity_and_invalid():
    assert EgoMotion.identity().valid
    bad = EgoMotion.invalid("too few points", n_points=3)
    assert not bad.valid and bad.inlier_ratio == 0.0
