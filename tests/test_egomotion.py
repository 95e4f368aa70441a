"""Ego-motion models on correspondences with an analytic answer."""

import math

import numpy as np
import pytest

from flowavoid.egomotion.base import EGOMOTION, NoEgoMotion, dense_correspondences
from flowavoid.egomotion.models import (
    AutoEgoMotion, EssentialEgoMotion, HomographyEgoMotion, estimate_foe, foe_from_homography,
    homography_flow, rotation_homography,
)
from flowavoid.types import CameraModel, FlowField, SparseFlow

CAM = CameraModel(320, 240)


def rot_y(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def project(P, K):
    p = (K @ P.T).T
    return (p[:, :2] / p[:, 2:3]).astype(np.float32)


def scene_points(n, rng, depth=(4.0, 30.0)):
    """Random static 3D points in front of the camera (x right, y down, z forward)."""
    z = rng.uniform(*depth, n)
    x = rng.uniform(-0.9, 0.9, n) * z * (CAM.width / 2) / CAM.fx
    y = rng.uniform(-0.9, 0.9, n) * z * (CAM.height / 2) / CAM.fy
    return np.stack([x, y, z], axis=1)


def correspondences(P, R, t, rng, noise_px=0.1, outlier_frac=0.0):
    """Camera moves by (R, t): a point P in the first camera is R @ P + t in the second."""
    p0 = project(P, CAM.K)
    P1 = (R @ P.T).T + t
    p1 = project(P1, CAM.K) + rng.normal(0, noise_px, p0.shape).astype(np.float32)
    out = rng.random(len(p0)) < outlier_frac
    p1[out] += rng.uniform(-15, 15, (int(out.sum()), 2)).astype(np.float32)
    return SparseFlow(p0, p1, np.ones(len(p0), bool), np.zeros(len(p0), np.float32)), out


def test_homography_recovers_a_pure_rotation_despite_outliers():
    rng = np.random.default_rng(1)
    R = rot_y(1.5)
    corr, outliers = correspondences(scene_points(400, rng), R, np.zeros(3), rng, outlier_frac=0.2)
    ego = HomographyEgoMotion().estimate(corr, CAM)
    assert ego.valid and ego.model == "homography"
    H_true = rotation_homography(R, CAM)
    pts = np.array([[10, 10, 1], [300, 200, 1], [160, 120, 1]], float).T
    a, b = ego.matrix @ pts, H_true @ pts
    np.testing.assert_allclose(a[:2] / a[2], b[:2] / b[2], atol=0.5)
    assert 0.7 < ego.inlier_ratio < 0.9 and ego.residual_px < 0.5


def test_too_few_points_is_a_reported_state_not_a_crash():
    rng = np.random.default_rng(2)
    corr, _ = correspondences(scene_points(5, rng), np.eye(3), np.zeros(3), rng)
    for est in (HomographyEgoMotion(), EssentialEgoMotion(), AutoEgoMotion()):
        ego = est.estimate(corr, CAM)
        assert not ego.valid and "too few" in ego.reason and ego.n_points == 5


def test_essential_finds_the_focus_of_expansion_of_forward_flight():
    rng = np.random.default_rng(3)
    t = np.array([0.25, 0.0, -1.0]) * 0.3  # camera moves forward and right: points move toward -z, -x
    # Camera translation T: P' = P - T.  Here T = (0.075, 0, 0.3): FOE at K T (direction of travel).
    T = -t  # the camera's own displacement
    R = rot_y(0.5)
    corr, _ = correspondences(scene_points(500, rng), R, t, rng)
    ego = EssentialEgoMotion().estimate(corr, CAM)
    assert ego.valid and ego.model == "essential" and ego.foe is not None
    foe_true = CAM.K @ (R.T @ T)  # the second camera's centre seen from the first
    foe_true = foe_true[:2] / foe_true[2]
    assert np.hypot(ego.foe[0] - foe_true[0], ego.foe[1] - foe_true[1]) < 6.0
    assert ego.translation[2] > 0.9  # forward


def test_gyro_rotation_derotates_before_fitting_translation():
    rng = np.random.default_rng(4)
    R = rot_y(2.0)
    corr, _ = correspondences(scene_points(300, rng), R, np.array([0.0, 0.0, -0.3]), rng)
    ego = EssentialEgoMotion().estimate(corr, CAM, rotation=R)
    assert ego.valid and "derotated" in ego.reason
    e1 = CAM.K @ (R.T @ np.array([0.0, 0.0, 0.3]))
    assert np.hypot(ego.foe[0] - e1[0] / e1[2], ego.foe[1] - e1[1] / e1[2]) < 2.0


def test_auto_picks_homography_for_rotation_and_essential_for_parallax():
    rng = np.random.default_rng(5)
    P = scene_points(500, rng, depth=(2.0, 40.0))
    rot, _ = correspondences(P, rot_y(2.0), np.zeros(3), rng)
    assert AutoEgoMotion().estimate(rot, CAM).model == "homography"
    fwd, _ = correspondences(P, rot_y(0.3), np.array([0.0, 0.0, -0.4]), rng)
    from flowavoid.types import Telemetry

    # Without the vehicle's word, moderate expansion keeps the homography (hand-held footage) ...
    assert AutoEgoMotion().estimate(fwd, CAM).model == "homography"
    # ... strong expansion brings in the essential model ...
    fast, _ = correspondences(P, rot_y(0.3), np.array([0.0, 0.0, -1.2]), rng)
    assert AutoEgoMotion().estimate(fast, CAM).model == "essential"
    # ... and so does the vehicle reporting that it flies forward.
    ego = AutoEgoMotion().estimate(fwd, CAM, telemetry=Telemetry(forward_mps=1.0))
    assert ego.model == "essential" and ego.scores["chosen"] == 1.0
    assert np.hypot(ego.foe[0] - CAM.cx, ego.foe[1] - CAM.cy) < 8.0


def test_estimate_foe_on_a_radial_field():
    rng = np.random.default_rng(6)
    pts = rng.uniform(0, 320, (300, 2)).astype(np.float32)
    foe = np.array([200.0, 90.0])
    flow = ((pts - foe) * rng.uniform(0.01, 0.1, (300, 1))).astype(np.float32)
    est, inl = estimate_foe(pts, flow)
    assert est is not None and np.hypot(est[0] - 200, est[1] - 90) < 1.0 and inl.mean() > 0.8


def radial_field(foe, n, rng, *, rate=0.04, outlier_frac=0.0, noise_px=0.0):
    """Points in a 320 x 240 image flowing along lines through ``foe`` (``rate`` < 0: toward it).

    Outliers have the same speed but point 30 to 150 degrees off the radial, so none of them
    can pass a 5 degree test against the true FOE.  Returns ``(points, flow, outlier mask)``.
    """
    pts = rng.uniform((0, 0), (320, 240), (n, 2))
    flow = (pts - foe) * rate + rng.normal(0, noise_px, (n, 2))
    out = np.arange(n) < round(outlier_frac * n)
    turn = np.radians(rng.uniform(30, 150, out.sum()) * rng.choice([-1, 1], out.sum()))
    c, s = np.cos(turn), np.sin(turn)
    fx, fy = flow[out, 0].copy(), flow[out, 1].copy()
    flow[out, 0], flow[out, 1] = c * fx - s * fy, s * fx + c * fy
    return pts.astype(np.float32), flow.astype(np.float32), out


@pytest.mark.parametrize("rate", [0.04, -0.04], ids=["forward", "backward"])
def test_estimate_foe_recovers_an_off_centre_foe_despite_30_percent_outliers(rate):
    pts, flow, out = radial_field(np.array([250.0, 60.0]), 200, np.random.default_rng(11), rate=rate,
                                  outlier_frac=0.3, noise_px=0.01)
    foe, inl = estimate_foe(pts, flow, rng=np.random.default_rng(3))
    assert foe is not None and math.hypot(foe[0] - 250.0, foe[1] - 60.0) < 0.5
    assert not inl[out].any()
    # Inliers are the moving static points (those within ~7 px of the FOE barely move).
    moving = np.linalg.norm(flow, axis=1) > 0.3
    assert inl[~out & moving].mean() > 0.95
    again, inl_again = estimate_foe(pts, flow, rng=np.random.default_rng(3))
    assert again == foe and np.array_equal(inl_again, inl)


@pytest.mark.parametrize("n_moving", [7, 8])
def test_estimate_foe_needs_eight_moving_points(n_moving):
    pts, flow, _ = radial_field(np.array([160.0, 120.0]), 100, np.random.default_rng(12))
    assert (np.linalg.norm(flow[:8], axis=1) > 0.3).all()
    flow[n_moving:] = 0.0  # the others are still (below min_flow_px)
    foe, inl = estimate_foe(pts, flow, rng=np.random.default_rng(4))
    if n_moving < 8:
        assert foe is None and inl.shape == (100,) and not inl.any()
    else:
        assert foe is not None and math.hypot(foe[0] - 160.0, foe[1] - 120.0) < 1e-3
        assert inl[:8].all() and not inl[8:].any()


def test_homography_flow_and_foe_of_a_zoom():
    assert np.abs(homography_flow(np.eye(3), (4, 5))).max() == 0
    T = np.array([[1, 0, 2.5], [0, 1, -1], [0, 0, 1.0]])
    f = homography_flow(T, (6, 8))
    np.testing.assert_allclose(f[..., 0], 2.5, atol=1e-5)
    np.testing.assert_allclose(f[..., 1], -1.0, atol=1e-5)
    s, c = 1.02, np.array([100.0, 80.0])
    Z = np.array([[s, 0, (1 - s) * c[0]], [0, s, (1 - s) * c[1]], [0, 0, 1]])
    np.testing.assert_allclose(foe_from_homography(Z), c, atol=1e-6)
    assert foe_from_homography(T) is None
    sub = homography_flow(Z, (240, 320), step=8)
    assert sub.shape == (30, 40, 2)


def test_registry_and_dense_sampling():
    assert set(EGOMOTION.names()) >= {"none", "homography", "essential", "auto"}
    assert NoEgoMotion().estimate(SparseFlow.empty(), CAM).valid
    flow = np.zeros((40, 60, 2), np.float32)
    flow[..., 0] = 1.5
    corr = dense_correspondences(FlowField(flow), 10)
    assert len(corr) == 4 * 6
    np.testing.assert_allclose(corr.displacement, [[1.5, 0.0]] * 24)
    with pytest.raises(Exception, match="method"):
        HomographyEgoMotion(method="nope")
