"""Ego-motion models fitted robustly to background correspondences.

* ``homography``: one global 3x3 homography (USAC / MAGSAC).  Exact for a rotating camera or a
  planar / distant scene; the hand-held and panning case.
* ``essential``: the essential matrix (translation-aware).  Gives the camera rotation, the
  translation direction and the focus of expansion; static points then flow along lines through
  the FOE whatever their depth (parallax), which is what lets the detector tell a close pole
  from a moving person in forward flight.
* ``auto``: fits the homography every frame, and the essential model too when the vehicle
  reports flying forward (or the homography shows both strong parallax and strong expansion);
  keeps whichever explains the background clearly better (robust residuals in comparable units,
  with a margin for the essential model's extra structure).  The choice and both scores are in
  ``EgoMotion.scores``.  Without the vehicle's word, hand-held footage stays with the
  homography: a translation model would take an object the camera follows for a point at
  infinity.

With a gyro, pass ``rotation`` (camera rotation between the frames): the estimators then
derotate first and fit only the translation.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field

from flowavoid.egomotion.base import EGOMOTION, EgoMotionEstimator
from flowavoid.settings import Settings
from flowavoid.types import CameraModel, EgoMotion, SparseFlow, Telemetry

__all__ = [
    "HomographyEgoMotion", "EssentialEgoMotion", "AutoEgoMotion",
    "homography_flow", "rotation_homography", "foe_from_homography", "estimate_foe",
]

_METHODS = {"magsac": "USAC_MAGSAC", "ransac": "RANSAC", "usac_fast": "USAC_FAST", "lmeds": "LMEDS"}


def _method(name: str) -> int:
    import cv2

    return int(getattr(cv2, _METHODS[name]))


def homography_flow(H: np.ndarray, shape: tuple[int, int], *, step: int = 1) -> np.ndarray:
    """The flow that homography ``H`` induces, ``(H, W, 2)`` float32 (on a ``step`` px grid if > 1).

    For ``step > 1`` the result has shape ``(ceil(H/step), ceil(W/step), 2)`` sampled at pixel
    centres ``step//2 + k*step``.

    The flow of pixel ``x`` is ``dehom(H x) - x`` (Hartley & Zisserman, *Multiple View
    Geometry*, 2nd ed., section 13.1: the homography a plane induces between two views).

    Examples
    --------
    A 10 % zoom about the centre ``(31.5, 23.5)`` of a 64 x 48 image: the centre stays, the
    top-left pixel moves 10 % further out.

    >>> import numpy as np
    >>> cx, cy, s = 31.5, 23.5, 1.1
    >>> H = np.array([[s, 0, (1 - s) * cx], [0, s, (1 - s) * cy], [0, 0, 1]])
    >>> flow = homography_flow(H, (48, 64))
    >>> flow.shape, flow.dtype.name
    ((48, 64, 2), 'float32')
    >>> [round(float(v), 2) for v in flow[0, 0]]
    [-3.15, -2.35]
    """
    h, w = shape
    off = step // 2 if step > 1 else 0
    xs = np.arange(off, w, step, dtype=np.float32)
    ys = np.arange(off, h, step, dtype=np.float32)
    Hf = H.astype(np.float32)
    # Separable form keeps this to a few passes over the image.
    num_x = Hf[0, 0] * xs[None, :] + (Hf[0, 1] * ys[:, None] + Hf[0, 2])
    num_y = Hf[1, 0] * xs[None, :] + (Hf[1, 1] * ys[:, None] + Hf[1, 2])
    out = np.empty((len(ys), len(xs), 2), np.float32)
    if abs(Hf[2, 0]) < 1e-9 and abs(Hf[2, 1]) < 1e-9:
        inv = 1.0 / Hf[2, 2]
        out[..., 0] = num_x * inv - xs[None, :]
        out[..., 1] = num_y * inv - ys[:, None]
    else:
        den = Hf[2, 0] * xs[None, :] + (Hf[2, 1] * ys[:, None] + Hf[2, 2])
        np.divide(num_x, den, out=out[..., 0])
        np.divide(num_y, den, out=out[..., 1])
        out[..., 0] -= xs[None, :]
        out[..., 1] -= ys[:, None]
    return out


def rotation_homography(R: np.ndarray, camera: CameraModel) -> np.ndarray:
    """The infinite homography ``K R K^-1``: the image motion a pure rotation ``R`` causes."""
    K = camera.K
    return K @ R @ np.linalg.inv(K)


def foe_from_homography(H: np.ndarray, *, min_expansion: float = 2e-3) -> tuple[float, float] | None:
    """The fixed point of a near-affine homography with significant zoom, or None.

    For forward flight over a distant or planar scene the homography is close to
    ``s * I + t`` with ``s > 1``; its fixed point is the focus of expansion (the fixed point
    solves ``(A - I) p = -t``; Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., section
    2.9, fixed points of a transformation).

    Examples
    --------
    A pure zoom about the centre of a 320 x 240 image puts the FOE at the centre; a pure
    translation has no fixed point that zooms:

    >>> import numpy as np
    >>> cx, cy, s = 159.5, 119.5, 1.05
    >>> H = np.array([[s, 0, (1 - s) * cx], [0, s, (1 - s) * cy], [0, 0, 1]])
    >>> [round(v, 3) for v in foe_from_homography(H)]
    [159.5, 119.5]
    >>> foe_from_homography(np.array([[1.0, 0, 5], [0, 1, 0], [0, 0, 1]])) is None
    True
    """
    A = H[:2, :2] / H[2, 2]
    t = H[:2, 2] / H[2, 2]
    M = A - np.eye(2)
    if abs(np.trace(M)) / 2.0 < min_expansion:
        return None
    try:
        p = np.linalg.solve(M, -t)
    except np.linalg.LinAlgError:
        return None
    return (float(p[0]), float(p[1]))


def estimate_foe(points: np.ndarray, flow: np.ndarray, *, iterations: int = 64, threshold_deg: float = 5.0,
                 min_flow_px: float = 0.3, rng: np.random.Generator | None = None) -> tuple[tuple[float, float] | None, np.ndarray]:
    """The focus of expansion of a translational (derotated) flow field, by RANSAC on flow lines.

    Every static point's translational flow lies on the line through the point and the FOE. Two
    lines give a candidate; the consensus counts flows within ``threshold_deg`` of pointing away
    from (or toward, for backward flight) the candidate.  Returns ``(foe or None, inlier mask)``.

    Method: RANSAC (Fischler & Bolles, CACM 1981) on the flow lines, whose common point is the
    FOE (Longuet-Higgins & Prazdny, Proc. R. Soc. B 1980), then least squares on the consensus.

    Examples
    --------
    A radial field about the centre of a 320 x 240 image, with 20 % outliers:

    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> pts = rng.uniform((0, 0), (320, 240), (200, 2)).astype(np.float32)
    >>> flow = ((pts - (159.5, 119.5)) * 0.05).astype(np.float32)
    >>> flow[:40] = rng.normal(0, 2, (40, 2))
    >>> foe, inliers = estimate_foe(pts, flow)
    >>> bool(np.allclose(foe, (159.5, 119.5), atol=0.5)), bool(inliers[40:].all())
    (True, True)
    """
    rng = rng or np.random.default_rng(0)
    mag = np.linalg.norm(flow, axis=1)
    usable = mag > min_flow_px
    n = int(usable.sum())
    inliers = np.zeros(len(points), bool)
    if n < 8:
        return None, inliers
    p = points[usable].astype(np.float64)
    d = flow[usable].astype(np.float64) / mag[usable, None]
    # Line through p with direction d: normal nrm, offset c = nrm . p
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
    c = np.sum(nrm * p, axis=1)
    cos_thr = math.cos(math.radians(threshold_deg))
    # All hypotheses at once: pair i with a distinct j (uniform over ordered pairs, like
    # choice(n, 2, replace=False)), one candidate per non-degenerate pair, scored in one array.
    i = rng.integers(0, n, iterations)
    j = (i + rng.integers(1, n, iterations)) % n
    candidates = _line_intersections(nrm, c, i, j)
    hits = _radial_hits(p, d, candidates, cos_thr)
    counts = np.count_nonzero(hits, axis=1)
    if counts.size == 0:
        return None, inliers
    k = int(np.argmax(counts))  # the first of equal counts wins
    if counts[k] < max(8, 0.3 * n):
        return None, inliers
    best, sel = candidates[k], hits[k]
    # Least-squares refinement on the consensus set.
    try:
        best = np.linalg.lstsq(nrm[sel], c[sel], rcond=None)[0]
    except np.linalg.LinAlgError:
        pass
    idx = np.nonzero(usable)[0]
    inliers[idx[sel]] = True
    return (float(best[0]), float(best[1])), inliers


def _line_intersections(nrm: np.ndarray, c: np.ndarray, i: np.ndarray, j: np.ndarray,
                        *, min_det: float = 1e-3) -> np.ndarray:
    """Where lines ``i`` and ``j`` (``nrm . x = c``) cross, ``(k, 2)``, near-parallel pairs dropped.

    ``nrm`` is ``(n, 2)`` unit normals, ``c`` ``(n,)`` offsets in pixels, ``i`` and ``j`` ``(m,)``
    indices; each 2x2 system is solved by Cramer's rule, and pairs whose determinant (the sine
    of the angle between the lines) is below ``min_det`` are left out, so ``k <= m``.
    """
    ai, bi, ci = nrm[i, 0], nrm[i, 1], c[i]
    aj, bj, cj = nrm[j, 0], nrm[j, 1], c[j]
    det = ai * bj - bi * aj
    ok = np.abs(det) >= min_det
    det = det[ok]
    x = (ci * bj - bi * cj)[ok] / det
    y = (ai * cj - ci * aj)[ok] / det
    return np.stack([x, y], axis=1)


def _radial_hits(p: np.ndarray, d: np.ndarray, foes: np.ndarray, cos_thr: float) -> np.ndarray:
    """``(k, n)`` bool: is unit flow direction ``d[n]`` at ``p[n]`` radial from candidate ``foes[k]``?

    Radial means ``|cos|`` of the angle between ``d`` and ``p - e`` above ``cos_thr`` (pointing
    away from or toward the candidate ``e``).  The test ``(d . (p - e))^2 > cos_thr^2 |p - e|^2``
    is a quadratic in ``e``, so it is evaluated as one ``(k, 6) x (6, n)`` product of the
    monomials ``1, ex, ey, ex^2, ex ey, ey^2`` with per-point coefficients: a single ``(k, n)``
    temporary instead of one per elementwise step.
    """
    ex, ey = foes[:, 0], foes[:, 1]
    monomials = np.stack([np.ones_like(ex), ex, ey, ex * ex, ex * ey, ey * ey], axis=1)
    px, py, dx, dy = p[:, 0], p[:, 1], d[:, 0], d[:, 1]
    dp = dx * px + dy * py
    c2 = cos_thr * cos_thr
    coefficients = np.stack([dp * dp - c2 * (px * px + py * py),
                             2.0 * (c2 * px - dp * dx),
                             2.0 * (c2 * py - dp * dy),
                             dx * dx - c2,
                             2.0 * dx * dy,
                             dy * dy - c2])
    # einsum, not @: this product is too small for BLAS threads, which on a busy two-core
    # machine made it erratic (1.4 to 16 ms a call at n = 2000, against under 1 ms).
    return np.einsum("km,mn->kn", monomials, coefficients) > 0.0


class _Common(Settings):
    method: Literal["magsac", "ransac", "usac_fast", "lmeds"] = Field("magsac", description="robust estimator")
    threshold_px: float = Field(1.0, gt=0, le=20, description="inlier threshold in pixels")
    confidence: float = Field(0.995, gt=0.5, lt=1.0, description="RANSAC confidence")
    max_iterations: int = Field(500, ge=10, le=100000, description="RANSAC iterations")
    min_points: int = Field(16, ge=8, description="fewer tracked background points than this: invalid estimate")
    min_inlier_ratio: float = Field(0.3, ge=0, le=1, description="fewer inliers than this fraction: invalid estimate")
    max_points: int = Field(400, ge=16, description="subsample to at most this many points (speed)")


class _Seeded(EgoMotionEstimator):
    """An estimator that subsamples points with its own seeded generator (restarted by reset)."""

    def __init__(self, settings=None, **overrides) -> None:  # type: ignore[no-untyped-def]
        super().__init__(settings, **overrides)
        self._rng = np.random.default_rng(0)

    def reset(self) -> None:
        self._rng = np.random.default_rng(0)


def _prepare(corr: SparseFlow, max_points: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    v = corr.valid()
    p, q = v.points, v.next_points
    if len(p) > max_points:
        sel = rng.choice(len(p), max_points, replace=False)
        p, q = p[sel], q[sel]
    return p, q


@EGOMOTION.register("homography")
class HomographyEgoMotion(_Seeded):
    """One robust global homography (rotation-dominated or distant / planar scenes)."""

    summary = "robust global homography (USAC / MAGSAC); rotation-dominated or distant scenes"

    class Settings(_Common):
        pass

    def estimate(self, correspondences: SparseFlow, camera: CameraModel, *,
                 rotation: np.ndarray | None = None, telemetry: Telemetry | None = None) -> EgoMotion:
        import cv2

        s = self.settings
        p, q = _prepare(correspondences, s.max_points, self._rng)
        n = len(p)
        if n < s.min_points:
            return EgoMotion.invalid(f"too few background points ({n} < {s.min_points})", n_points=n)
        H, mask = cv2.findHomography(p, q, _method(s.method), s.threshold_px, maxIters=s.max_iterations,
                                     confidence=s.confidence)
        if H is None or mask is None or not np.all(np.isfinite(H)):
            return EgoMotion.invalid("homography fit failed (degenerate points)", n_points=n)
        inl = mask.ravel().astype(bool)
        n_in = int(inl.sum())
        pred = cv2.perspectiveTransform(p[inl][None].astype(np.float64), H)[0] if n_in else np.zeros((0, 2))
        res = float(np.median(np.linalg.norm(pred - q[inl], axis=1))) if n_in else float("nan")
        valid = n_in >= s.min_points and n_in / n >= s.min_inlier_ratio
        reason = "" if valid else f"too few inliers ({n_in} of {n})"
        return EgoMotion(model="homography", matrix=H, foe=foe_from_homography(H), inliers=n_in, n_points=n,
                         residual_px=res, valid=valid, reason=reason)


@EGOMOTION.register("essential")
class EssentialEgoMotion(_Seeded):
    """Rotation + translation direction from the essential matrix; FOE and parallax-aware residuals."""

    summary = "essential matrix (rotation + translation, FOE); forward flight near obstacles"

    class Settings(_Common):
        max_points: int = Field(200, ge=16, description="subsample to at most this many points (the 5-point solver is costly)")
        velocity_foe: bool = Field(True, description="take the direction of travel from the vehicle's velocity when it reports one")
        min_speed_mps: float = Field(0.2, ge=0, description="slower than this the velocity says nothing about the FOE")
        camera_pitch_deg: float = Field(0.0, ge=-90, le=90, description="camera tilt relative to the body, up positive")
        min_translation_px: float = Field(0.3, ge=0, description="derotated flow below this carries no direction; fewer than 10 % of points above it: FOE undefined")

    def estimate(self, correspondences: SparseFlow, camera: CameraModel, *,
                 rotation: np.ndarray | None = None, telemetry: Telemetry | None = None) -> EgoMotion:
        s = self.settings
        p, q = _prepare(correspondences, s.max_points, self._rng)
        n = len(p)
        if n < s.min_points:
            return EgoMotion.invalid(f"too few background points ({n} < {s.min_points})", n_points=n)
        vdir = self._velocity_dir(telemetry)
        if rotation is not None:
            return self._with_rotation(p, q, camera, np.asarray(rotation, np.float64), vdir)
        return self._full(p, q, camera, vdir)

    def _velocity_dir(self, telemetry: Telemetry | None) -> np.ndarray | None:
        """The direction of travel in camera axes (x right, y down, z forward), from telemetry."""
        s = self.settings
        if not s.velocity_foe or telemetry is None:
            return None
        v = np.array([telemetry.lateral_mps, -telemetry.vertical_mps, telemetry.forward_mps], np.float64)
        if not np.all(np.isfinite(v)) or np.linalg.norm(v) < s.min_speed_mps:
            return None
        pitch = math.radians(s.camera_pitch_deg)  # camera tilted up by pitch: rotate body -> camera
        c, si = math.cos(pitch), math.sin(pitch)
        cam = np.array([v[0], c * v[1] + si * v[2], -si * v[1] + c * v[2]])
        return cam / np.linalg.norm(cam)

    def _result(self, p: np.ndarray, q: np.ndarray, camera: CameraModel, R: np.ndarray,
                inl: np.ndarray, reason_prefix: str = "", velocity_dir: np.ndarray | None = None) -> EgoMotion:
        import cv2

        s = self.settings
        n = len(p)
        H_rot = rotation_homography(R, camera)
        # Derotated flow lives in the second camera's orientation: positions p_rot = H_rot p,
        # translational flow q - p_rot radiates from the second image's epipole e2; the FOE in
        # the first frame's pixels (where the detector works) is H_rot^-1 e2.
        p_rot = cv2.perspectiveTransform(p[None].astype(np.float64), H_rot)[0].astype(np.float32)
        derot = q - p_rot
        mags = np.linalg.norm(derot[inl], axis=1) if inl.any() else np.zeros(0)
        trans_mag = float(np.percentile(mags, 75)) if len(mags) else 0.0
        foe2 = None
        if velocity_dir is not None and abs(velocity_dir[2]) > 0.2:
            # The vehicle knows where it is going: the FOE is the velocity's image.
            e = camera.K @ velocity_dir
            foe2 = (float(e[0] / e[2]), float(e[1] / e[2]))
        # Distant structure and sky barely move in forward flight; the FOE needs only enough
        # points that do (estimate_foe ignores the still ones).
        elif np.count_nonzero(mags >= s.min_translation_px) >= max(8, 0.1 * len(mags)):
            foe2, _ = estimate_foe(p_rot[inl], derot[inl], min_flow_px=s.min_translation_px, rng=self._rng)
        n_in = int(inl.sum())
        translation = None
        res = float("nan")
        foe = None
        if foe2 is not None:
            radial = p_rot[inl] - np.array(foe2, np.float32)
            rn = np.linalg.norm(radial, axis=1) + 1e-6
            perp = np.abs(radial[:, 0] * derot[inl][:, 1] - radial[:, 1] * derot[inl][:, 0]) / rn
            res = float(np.median(perp))
            e1 = np.linalg.solve(H_rot, np.array([foe2[0], foe2[1], 1.0]))
            if abs(e1[2]) > 1e-9:
                foe = (float(e1[0] / e1[2]), float(e1[1] / e1[2]))
            ray = np.linalg.solve(camera.K, np.array([foe2[0], foe2[1], 1.0]))
            # Expanding flow (forward flight) means the FOE is the direction of travel.
            radial_sign = float(np.sign(np.median(np.sum(radial * derot[inl], axis=1))))
            translation = (ray / np.linalg.norm(ray)) * (radial_sign or 1.0)
        valid = n_in >= s.min_points and n_in / n >= s.min_inlier_ratio
        reason = reason_prefix
        if foe2 is not None and foe is None:
            reason = "FOE at infinity in the first frame"
        if not valid:
            reason = f"too few inliers ({n_in} of {n})"
        elif foe is None:
            reason = "translation too small or inconsistent: FOE undefined"
        return EgoMotion(model="essential", matrix=H_rot, foe=foe, inliers=n_in, n_points=n, residual_px=res,
                         valid=valid, reason=reason, translation=translation,
                         scores={"translation_px": trans_mag})

    def _with_rotation(self, p: np.ndarray, q: np.ndarray, camera: CameraModel, R: np.ndarray,
                       vdir: np.ndarray | None) -> EgoMotion:
        inl = np.ones(len(p), bool)
        how = "derotated with the vehicle's rotation" + ("; FOE from its velocity" if vdir is not None else "")
        return self._result(p, q, camera, R, inl, how, vdir)

    def _full(self, p: np.ndarray, q: np.ndarray, camera: CameraModel, vdir: np.ndarray | None = None) -> EgoMotion:
        import cv2

        s = self.settings
        E, mask = cv2.findEssentialMat(p.astype(np.float64), q.astype(np.float64), camera.K, _method(s.method),
                                       s.confidence, s.threshold_px, maxIters=s.max_iterations)
        if E is None or mask is None or E.shape != (3, 3):
            return EgoMotion.invalid("essential fit failed (degenerate or pure rotation)", n_points=len(p))
        inl = mask.ravel().astype(bool)
        _, R, _, _ = cv2.recoverPose(E, p.astype(np.float64), q.astype(np.float64), camera.K, mask=mask.copy())
        return self._result(p, q, camera, R, inl, "FOE from the vehicle's velocity" if vdir is not None else "", vdir)


@EGOMOTION.register("auto")
class AutoEgoMotion(EgoMotionEstimator):
    """Per frame, the model (homography or essential) that explains the background better."""

    summary = "homography every frame; essential too when the vehicle flies forward (or expansion is strong); keeps the better one"

    class Settings(Settings):
        homography: HomographyEgoMotion.Settings = Field(default_factory=HomographyEgoMotion.Settings)
        essential: EssentialEgoMotion.Settings = Field(default_factory=EssentialEgoMotion.Settings)
        parallax_trigger_px: float = Field(0.6, ge=0, description="homography 80th-percentile residual above which the essential model is tried ...")
        expansion_trigger: float = Field(0.03, ge=0, description="... when the homography also zooms by more than this per frame (strong forward motion)")
        min_forward_mps: float = Field(0.2, ge=0, description="when the vehicle reports flying forward at least this fast, the essential model is always tried")
        penalty_px: float = Field(0.1, ge=0, description="margin, in pixels, the essential model's score must beat")
        essential_ratio: float = Field(0.7, gt=0, le=1, description="the essential model is chosen when its score is below this fraction of the homography's")

    def __init__(self, settings=None, **overrides) -> None:  # type: ignore[no-untyped-def]
        super().__init__(settings, **overrides)
        self.h = HomographyEgoMotion(self.settings.homography)
        self.e = EssentialEgoMotion(self.settings.essential)

    def reset(self) -> None:
        self.h.reset()
        self.e.reset()

    def estimate(self, correspondences: SparseFlow, camera: CameraModel, *,
                 rotation: np.ndarray | None = None, telemetry: Telemetry | None = None) -> EgoMotion:
        import cv2

        s = self.settings
        if rotation is not None:
            return self.e.estimate(correspondences, camera, rotation=rotation, telemetry=telemetry)
        hom = self.h.estimate(correspondences, camera)
        if not hom.valid or hom.matrix is None:
            ess = self.e.estimate(correspondences, camera, telemetry=telemetry)
            return ess if ess.valid else hom
        v = correspondences.valid()
        pred = cv2.perspectiveTransform(v.points[None].astype(np.float64), hom.matrix)[0]
        res = np.linalg.norm(pred - v.next_points, axis=1)
        p80 = float(np.percentile(res, 80))
        zoom = abs(float(np.trace(hom.matrix[:2, :2] / hom.matrix[2, 2])) / 2.0 - 1.0)
        scores = {"homography_p80_px": p80, "zoom": zoom}
        forward = telemetry is not None and math.isfinite(telemetry.forward_mps) and telemetry.forward_mps >= s.min_forward_mps
        # Without the vehicle's word, a translation model is only tried on strong evidence of
        # forward motion: on hand-held or panning footage it would explain an object that the
        # camera follows (zero flow) as a static point at infinity and miss it.
        if not forward and (p80 < s.parallax_trigger_px or zoom < s.expansion_trigger):
            return _with_scores(hom, {**scores, "chosen": 0.0})
        ess = self.e.estimate(correspondences, camera, telemetry=telemetry)
        if not ess.valid or ess.foe is None:
            return _with_scores(hom, {**scores, "chosen": 0.0})
        # Robust per-model scores in comparable units.  The homography's residual is a 2-D
        # endpoint error; the essential model's is the 1-D distance from the FOE line, whose
        # median is ~1.75x smaller for the same isotropic noise, so it is scaled up.  The
        # essential model also fits a depth per point (GRIC's structure term): it must be
        # clearly better, by a ratio and a margin, before it is chosen.
        h_score = float(np.median(res))
        e_score = 1.75 * ess.residual_px + s.penalty_px
        scores.update({"homography_score": h_score, "essential_score": e_score})
        if e_score < s.essential_ratio * h_score:
            return _with_scores(ess, {**scores, **ess.scores, "chosen": 1.0})
        return _with_scores(hom, {**scores, "chosen": 0.0})


def _with_scores(ego: EgoMotion, scores: dict[str, float]) -> EgoMotion:
    from dataclasses import replace

    return replace(ego, scores={**ego.scores, **scores})
