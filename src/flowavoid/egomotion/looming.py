"""Frame-wide looming: the time to contact of what fills the view, from the flow's expansion.

A plane seen head-on (a wall, a door, a trunk close up) expands exactly as a homography, so an
ego-motion model explains it completely and the residual detector sees nothing.  The expansion
itself is the classic cue: for a surface approaching the camera the flow is
``(x - FOE) / tau`` and its divergence ``du/dx + dv/dy`` is ``2 / tau`` (``tau`` in frames).
Insects and the optic-flow landings of small drones stop on exactly this (de Croon et al.,
"Optic-flow based slope estimation for autonomous landing", IJMAV 2013; Paparazzi's
``optical_flow_landing``).

Per frame pair, on a coarse grid of the flow (about 40 cells across: a few hundred
microseconds):

1. **Derotation.**  The camera's rotation (the gyro's, or the essential model's rotation part)
   is subtracted; a homography is *not* (its zoom is the signal).
2. **Frame-wide fit.**  A robust (Huber-weighted) affine fit ``flow = b + A (x - c)`` over the
   flight corridor; ``trace(A)`` is the divergence, its standard error from the fit gives the
   confidence, and the cells the fit explains (over the whole frame) are the looming region: a
   wall filling the view is one region whatever its texture.
3. **Expanding region.**  When the corridor as a whole does not loom (an object approaching a
   hovering camera covers only part of it), the local divergence of the smoothed grid marks
   expanding cells; the largest group inside the corridor is fitted the same way.
4. **Collision course.**  Something the camera will hit expands about a point inside its own
   image (its bearing holds still); traffic passing by, or a cluster of cars coming down a road
   toward a static camera, expands about a point beside it (the road's vanishing point).  So a
   looming surface must *surround* its focus of expansion: in every direction from the FOE the
   nearest cells where the motion is measurable must move with the expansion (region: belong to
   the region).  An open arc wider than a half-plane (:func:`open_arc_deg`, 210 degrees: the
   FOE on the surface's edge opens 180, a grazing course that a drone's body still hits) means
   the FOE lies beside the surface, and the result is reported with its TTC but does not loom.
5. **Confirmation.**  A real approach goes on: the looming is declared once two consecutive
   frames loom with agreeing times to contact (the later one about the earlier one minus the
   time between them); a single frame of flow gone wrong does not.  The TTC is reported from
   the first frame either way.

6. **Long baseline** (``baseline_s``, off by default).  The flow's noise under compression,
   exposure changes and pixel noise hardly depends on how far the image moved, while an
   approach's expansion grows with the time between the frames; at creeping speed a distant
   scene's expansion per frame is a fraction of a pixel and the per-frame TTC is mostly noise.
   :class:`LongBaseline` gives the flow from the newest frame at least ``baseline_s`` old to
   this one (computed at ``baseline_width``), the gyro's rotations over the span composed; the
   fitted expansion then times the newest frame (a surface ``Z`` away that was ``Z + v T``
   away ``T`` earlier has expanded by ``v T / Z``: ``tau = Z / v``).

The result is a :class:`~flowavoid.types.Looming` (``ttc_s``, ``confidence``, ``valid``,
``why``, ``region``); :func:`looming_detection` turns a short, confident one into a
``"looming"`` detection for the tracker and the planner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import Field

from flowavoid.settings import Configurable, Settings
from flowavoid.types import CameraModel, Detections, EgoMotion, FlowField, Looming, Telemetry

__all__ = ["AffineFlowFit", "fit_affine_flow", "LoomingEstimator", "looming_detection", "corridor_box", "with_detection",
           "open_arc_deg", "derotation_homography", "LongBaseline", "BaselinePair", "span_time_scale"]


@dataclass(frozen=True)
class AffineFlowFit:
    """A robust affine fit ``flow = b + A (x - centre)`` of a set of flow vectors.

    ``A`` is ``(2, 2)`` (``A[i, j] = d flow_i / d x_j``, per frame), ``b`` ``(2,)`` pixels per
    frame, ``sigma_px`` the robust per-component residual scale, ``divergence_se`` the standard
    error of ``trace(A)``, ``inliers`` ``(N,)`` bool (residual within 3 sigma, at least 0.25 px).
    """

    A: np.ndarray
    b: np.ndarray
    centre: np.ndarray
    sigma_px: float
    divergence_se: float
    inliers: np.ndarray

    @property
    def divergence(self) -> float:
        """``du/dx + dv/dy`` per frame: ``2 / tau`` for a frontal surface ``tau`` frames away."""
        return float(self.A[0, 0] + self.A[1, 1])

    @property
    def ttc_frames(self) -> float:
        """``2 / divergence`` frames, ``inf`` when the flow does not expand."""
        d = self.divergence
        return 2.0 / d if d > 1e-6 else math.inf

    @property
    def fixed_point(self) -> tuple[float, float] | None:
        """Where the fitted flow is zero (the FOE of an approach), or None when ``A`` is singular."""
        (a, b), (c, d) = (float(v) for v in self.A[0]), (float(v) for v in self.A[1])
        det = float(a * d - b * c)
        if abs(det) < 1e-12:
            return None
        bx, by = float(self.b[0]), float(self.b[1])
        x = float(self.centre[0]) - (d * bx - b * by) / det
        y = float(self.centre[1]) - (a * by - c * bx) / det
        return (x, y) if math.isfinite(x) and math.isfinite(y) else None

    def predict(self, points: np.ndarray) -> np.ndarray:
        """Fitted flow at ``(N, 2)`` points, ``(N, 2)`` float64."""
        return self.b[None, :] + (np.asarray(points, np.float64) - self.centre) @ self.A.T


def fit_affine_flow(points: np.ndarray, flows: np.ndarray, *, weights: np.ndarray | None = None,
                    iterations: int = 2, huber_k: float = 2.0) -> AffineFlowFit | None:
    """Robust affine fit of flow vectors (iteratively reweighted least squares, Huber weights).

    Parameters
    ----------
    points, flows:
        ``(N, 2)`` positions (pixels) and their flow (pixels per frame); ``N >= 6``.
    weights:
        Optional ``(N,)`` prior weights (the flow backend's confidence).

    Huber-weighted refits, the last one without the residuals beyond 3 sigma.  Returns None
    when the points do not span two dimensions.  Method: the affine
    (first-order) flow model and its divergence, Koenderink & van Doorn, "Invariant properties
    of the motion parallax field due to the movement of rigid bodies relative to an observer",
    Optica Acta 1975; Huber IRLS as in Holland & Welsch, 1977.

    Examples
    --------
    A pure zoom about the centre ``(159.5, 119.5)`` of a 320 x 240 image that meets the camera
    in 25 frames: divergence ``2 / 25``, the fixed point at the centre.

    >>> import numpy as np
    >>> ys, xs = np.mgrid[4:240:8, 4:320:8].astype(np.float64)
    >>> pts = np.column_stack([xs.ravel(), ys.ravel()])
    >>> fit = fit_affine_flow(pts, (pts - (159.5, 119.5)) / 25.0)
    >>> round(fit.divergence, 4), round(fit.ttc_frames, 2), [round(v, 2) for v in fit.fixed_point]
    (0.08, 25.0, [159.5, 119.5])
    """
    p = np.asarray(points, np.float64)
    f = np.asarray(flows, np.float64)
    n = len(p)
    lo, hi = (p.min(axis=0), p.max(axis=0)) if n else (np.zeros(2), np.zeros(2))
    if n < 6 or hi[0] - lo[0] < 1e-6 or hi[1] - lo[1] < 1e-6:
        return None
    if weights is None:
        prior, used, n_used = np.ones(n), None, n
    else:
        prior = np.clip(np.asarray(weights, np.float64), 0.0, None)
        used = prior > 0
        n_used = int(np.count_nonzero(used))
    if n_used < 6:
        return None
    centre = p.mean(axis=0)
    X = np.empty((n, 3))
    X[:, 0] = 1.0
    X[:, 1:] = p - centre
    w = prior
    coef = np.zeros((3, 2))
    sigma = 0.0
    for it in range(iterations + 1):
        # Normal equations of the weighted fit (3 x 3, inverted in closed form): the per-frame
        # cost is a few passes over the cells, not a general solver's overhead.
        Xw = X * w[:, None]
        inv = _inverse3(Xw.T @ X)
        if inv is None:
            return None
        coef = inv @ (Xw.T @ f)
        e = f - X @ coef
        r = np.sqrt(np.einsum("ij,ij->i", e, e))
        # The median length of a 2-D Gaussian residual is 1.1774 sigma (Rayleigh).
        ru = r[used] if used is not None and n_used < n else r
        sigma = float(np.partition(ru, n_used // 2)[n_used // 2]) / 1.1774 + 1e-6
        if it == iterations - 1:  # the last fit leaves gross outliers out altogether
            w = prior * (r <= max(3.0 * sigma, 0.25))
        else:
            w = prior * np.minimum(1.0, huber_k * sigma / np.maximum(r, 1e-12))
    cov = _inverse3((X * w[:, None]).T @ X)
    if cov is None:
        return None
    se = sigma * math.sqrt(max(0.0, cov[1, 1] + cov[2, 2]))
    inliers = r <= max(3.0 * sigma, 0.25)
    return AffineFlowFit(A=coef[1:].T.copy(), b=coef[0].copy(), centre=centre, sigma_px=sigma,
                         divergence_se=se, inliers=inliers)


def _inverse3(m: np.ndarray) -> np.ndarray | None:
    """Inverse of a symmetric 3 x 3 matrix by cofactors, or None when it is (nearly) singular."""
    a, b, c = m[0, 0], m[0, 1], m[0, 2]
    d, e, f = m[1, 1], m[1, 2], m[2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * c00 + b * c01 + c * c02
    if not abs(det) > 1e-12 * max(1.0, abs(a * d * f)):
        return None
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    return np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]]) / det


def corridor_box(camera: CameraModel, half_width_deg: float, half_height_deg: float) -> tuple[float, float, float, float]:
    """The flight corridor's rectangle in pixels ``(x0, y0, x1, y1)``, clipped to the image.

    Examples
    --------
    >>> from flowavoid.types import CameraModel
    >>> cam = CameraModel(320, 240, hfov_deg=90.0)   # fx = 160
    >>> [round(v, 1) for v in corridor_box(cam, 45.0, 10.0)]
    [0.0, 91.3, 319.0, 147.7]
    """
    dx = math.tan(math.radians(half_width_deg)) * camera.fx
    dy = math.tan(math.radians(half_height_deg)) * camera.fy
    return (max(0.0, camera.cx - dx), max(0.0, camera.cy - dy),
            min(camera.width - 1.0, camera.cx + dx), min(camera.height - 1.0, camera.cy + dy))


class LoomingEstimator(Configurable):
    """Frame-wide time to contact from the flow's expansion (module docstring).

    The only state across frames is the confirmation streak (``reset()`` forgets it).
    """

    class Settings(Settings):
        cells_across: int = Field(32, ge=8, le=200, description="coarse grid: this many cells across the width")
        looming_ttc_s: float = Field(2.5, gt=0, le=30, description="a looming detection when the time to contact is below this")
        min_confidence: float = Field(0.6, ge=0, le=1, description="... and its confidence at least this")
        t_scale: float = Field(6.0, gt=0, description="divergence / standard error at which the confidence reaches 0.39 (neighbouring flow errors are correlated: the fit's own error is optimistic)")
        frame_inlier_frac: float = Field(0.6, gt=0, le=1, description="the corridor looms as a whole when one expansion explains at least this fraction of it")
        region_min_frac: float = Field(0.025, gt=0, le=1, description="smallest expanding region, fraction of the frame (of its coarse grid cells)")
        region_contrast: float = Field(1.5, ge=1, description="an expanding region must expand this many times faster than the frame as a whole")
        min_isotropy: float = Field(0.35, ge=0, le=1, description="an expanding region must grow in both directions: the smaller of du/dx and dv/dy at least this fraction of the larger")
        region_max_residual: float = Field(0.25, gt=0, le=1, description="an expanding region's fit must explain its flow to within this fraction of the expansion flow at its edge")
        foe_margin_frac: float = Field(0.0, ge=0, le=5, description="an expanding region looms only when its expansion's centre lies within its box grown by this fraction")
        max_open_arc_deg: float = Field(210.0, ge=30, le=360, description="collision course: a looming surface surrounds its expansion's centre (FOE); an arc this wide around the FOE whose nearest cells are not the surface means the FOE lies outside it: motion past the camera, not toward it. 180 is the FOE on the surface's edge (a grazing course, which a body of any size still hits); one 30-degree sector more is clearly beside it (360: off)")
        baseline_s: float = Field(0.0, ge=0.0, le=1.0, description="time the expansion over at least this many seconds (the flow from the newest frame at least that old to this one; 0: consecutive frames). Compression and sensor noise in the flow do not grow with the time between the frames, the expansion does: a slow approach is timed with less noise, and the time to contact is still the newest frame's")
        baseline_width: int = Field(160, ge=0, le=4096, description="... that flow computed at this width (0: the processing width) and scaled back up: the grid has only cells_across cells")
        confirm_frames: int = Field(2, ge=1, le=10, description="a looming is declared once this many consecutive frames loom with agreeing times to contact (1: at once); the TTC is reported from the first")
        confirm_tolerance: float = Field(0.5, gt=0, le=5, description="... agreeing: within this fraction of the previous TTC, once the time between the frames is taken off it")
        surround_min_flow_px: float = Field(0.75, gt=0, description="frame-wide: the cells around the FOE are judged where the expansion predicts at least this flow (a still cell then misses the fit's tolerance)")
        min_cells: int = Field(24, ge=6, description="fewer usable cells: no estimate")
        min_flow_px: float = Field(0.05, ge=0, description="expansion whose flow at the region's edge is below this is not timed (pixels per frame)")
        corridor_half_width_deg: float = Field(18.0, gt=0, le=90, description="flight corridor searched for expanding regions, horizontal half-angle")
        corridor_half_height_deg: float = Field(15.0, gt=0, le=90, description="... vertical half-angle")

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self._cells: tuple[tuple[int, int, int, int], np.ndarray] | None = None  # cell centres per size
        self._corridor: tuple[Any, np.ndarray] | None = None  # corridor cells per grid
        self._uniform = True  # this frame's cells all weigh the same
        self.debug: dict[str, Any] = {}
        self._streak: tuple[int, float] = (0, math.inf)  # consecutive agreeing looming frames, the last TTC

    def reset(self) -> None:
        """Forget the frames before (the confirmation streak; the cell-centre memo is only a cache)."""
        self._streak = (0, math.inf)

    def estimate(self, flow: FlowField | None, camera: CameraModel, *, dt_s: float, ego: EgoMotion | None = None,
                 rotation: np.ndarray | None = None, telemetry: Telemetry | None = None,
                 derotation: np.ndarray | None = None, step_s: float | None = None,
                 span_speed_mps: float | None = None) -> Looming:
        """The frame-wide looming of one flow field (``dt_s`` seconds between its frames).

        ``derotation`` (a ``3 x 3`` homography, older to newer pixels) replaces the rotation
        taken from ``rotation`` or ``ego``; ``step_s`` is the time since the previous call when
        the flow spans more than one step (:class:`LongBaseline`), for the confirmation;
        ``span_speed_mps`` the mean forward speed over that span (:func:`span_time_scale`).
        """
        self.debug = {}
        if flow is None:
            return Looming.invalid("no dense flow (looming needs a flow field)")
        if not (0.0 < dt_s < 2.0) or not math.isfinite(dt_s):
            dt_s = 1.0 / 30.0  # timestamps that do not advance: assume a video rate
        dt_s *= span_time_scale(span_speed_mps, None if telemetry is None else telemetry.forward_mps)
        if derotation is None:
            h, w = flow.shape
            derotation = derotation_homography(camera.scaled(w, h), ego, rotation)
        pts, vec, wts, grid = self._grid(flow, derotation)
        usable = wts > 0
        if int(usable.sum()) < self.settings.min_cells:
            return Looming.invalid(f"too few usable flow cells ({int(usable.sum())})")
        result = self._frame_wide(pts, vec, wts, grid, camera, dt_s)
        if result.source != "frame":
            region = self._region(pts, vec, wts, grid, camera, dt_s, result.divergence_per_frame)
            if region is not None and region.ttc_s < result.ttc_s and region.confidence >= self.settings.min_confidence:
                result = region
        step = dt_s if step_s is None or not (0.0 < step_s < dt_s) else step_s
        result = self._confirmed(result, step)
        if telemetry is not None and math.isfinite(telemetry.forward_mps) and telemetry.forward_mps > 0.1 \
                and math.isfinite(result.ttc_s):
            from dataclasses import replace

            result = replace(result, distance_m=result.ttc_s * telemetry.forward_mps)
        return result

    def _confirmed(self, result: Looming, dt_s: float) -> Looming:
        """``result``, held back (reported, not looming) until ``confirm_frames`` frames in a row agree.

        A real approach's time to contact falls by the time between frames; frames agree when
        each TTC lies within ``confirm_tolerance`` of the one before it minus ``dt_s``.
        """
        s = self.settings
        count, last = self._streak
        if not result.source:
            self._streak = (0, math.inf)
            return result
        agrees = count > 0 and abs(result.ttc_s - (last - dt_s)) <= s.confirm_tolerance * max(last, dt_s)
        count = count + 1 if agrees else 1
        self._streak = (count, result.ttc_s)
        if count >= s.confirm_frames:
            return result
        from dataclasses import replace

        return replace(result, source="", why=f"{result.why}; to be confirmed ({count} of {s.confirm_frames} frames)")

    # ------------------------------------------------------------------------------------
    def _grid(self, flow: FlowField, H_rot: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int, float, float]]:
        """Cell centres ``(N, 2)``, mean flow less ``H_rot``'s ``(N, 2)``, weights ``(N,)``, (gh, gw, cell w, cell h)."""
        import cv2

        h, w = flow.shape
        gw = max(4, min(self.settings.cells_across, w // 2))
        gh = max(3, int(round(gw * h / w)))
        coarse = cv2.resize(flow.flow, (gw, gh), interpolation=cv2.INTER_AREA).astype(np.float64)
        cw, ch = w / gw, h / gh
        if self._cells is None or self._cells[0] != (gh, gw, h, w):
            gx, gy = np.meshgrid((np.arange(gw) + 0.5) * cw - 0.5, (np.arange(gh) + 0.5) * ch - 0.5)
            self._cells = ((gh, gw, h, w), np.column_stack([gx.ravel(), gy.ravel()]))
        pts = self._cells[1]
        vec = coarse.reshape(-1, 2)
        if H_rot is not None:
            hom = np.column_stack([pts, np.ones(len(pts))]) @ np.asarray(H_rot, np.float64).T
            vec = vec - (hom[:, :2] / hom[:, 2:3] - pts)
        wts = np.ones(len(pts))
        self._uniform = flow.confidence is None  # every cell weighs the same (no backend confidence)
        if flow.confidence is not None:
            wts = cv2.resize(flow.confidence, (gw, gh), interpolation=cv2.INTER_AREA).astype(np.float64).ravel()
        if not np.isfinite(vec).all():
            wts = np.where(np.isfinite(vec).all(axis=1), wts, 0.0)
            vec = np.nan_to_num(vec)
            self._uniform = False
        return pts, vec, wts, (gh, gw, cw, ch)

    def _in_corridor(self, pts: np.ndarray, grid: tuple[int, int, float, float], camera: CameraModel) -> np.ndarray:
        """Which cells (flat bool) lie in the flight corridor (remembered per grid and camera)."""
        key = (grid, camera.hfov_deg)
        if self._corridor is None or self._corridor[0] != key:
            s = self.settings
            cam = camera.scaled(int(round(grid[1] * grid[2])), int(round(grid[0] * grid[3])))
            x0, y0, x1, y1 = corridor_box(cam, s.corridor_half_width_deg, s.corridor_half_height_deg)
            self._corridor = (key, (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1))
        return self._corridor[1]

    def _confidence(self, fit: AffineFlowFit, inlier_frac: float) -> float:
        t = fit.divergence / max(fit.divergence_se, 1e-9)
        if t <= 0:
            return 0.0
        return float(np.clip((1.0 - math.exp(-0.5 * (t / self.settings.t_scale) ** 2)) * inlier_frac, 0.0, 1.0))

    def _looming_of(self, fit: AffineFlowFit, sel: np.ndarray, pts: np.ndarray, inlier_frac: float,
                    dt_s: float, grid: tuple[int, int, float, float], source: str, why: str,
                    min_inlier_frac: float = 0.0) -> Looming:
        """A :class:`Looming` from a fit over the cells ``sel`` (its region is their box).

        ``source`` is kept only when the result looms: timed, shorter than ``looming_ttc_s``, at
        least ``min_confidence``, with at least ``min_inlier_frac`` of the cells explained.
        """
        s = self.settings
        gh, gw, cw, ch = grid
        tau = fit.ttc_frames
        q = pts[sel]
        region, extent = None, 0.0
        if len(q):
            lo, hi = q.min(axis=0), q.max(axis=0)
            extent = 0.5 * math.hypot(float(hi[0] - lo[0]), float(hi[1] - lo[1]))  # centre to corner
            region = (max(0.0, float(lo[0]) - cw / 2 + 0.5), max(0.0, float(lo[1]) - ch / 2 + 0.5),
                      min(gw * cw - 1.0, float(hi[0]) + cw / 2 - 0.5), min(gh * ch - 1.0, float(hi[1]) + ch / 2 - 0.5))
        if math.isfinite(tau) and fit.divergence / 2.0 * extent < s.min_flow_px:
            tau = math.inf  # expansion too slow to time within the region
        conf = self._confidence(fit, inlier_frac) if math.isfinite(tau) else 0.0
        ttc_s = tau * dt_s
        looms = (math.isfinite(ttc_s) and ttc_s < s.looming_ttc_s and conf >= s.min_confidence
                 and inlier_frac >= min_inlier_frac)
        return Looming(ttc_s=ttc_s, confidence=conf, valid=True,
                       why=f"{why}: divergence {fit.divergence:+.4f}/frame (se {fit.divergence_se:.4f}), "
                           f"ttc {ttc_s:.2f} s" if math.isfinite(ttc_s) else f"{why}: not expanding",
                       region=region, region_frac=float(np.count_nonzero(sel)) / len(sel),
                       divergence_per_frame=fit.divergence, foe=fit.fixed_point, source=source if looms else "")

    def _frame_wide(self, pts: np.ndarray, vec: np.ndarray, wts: np.ndarray, grid: tuple[int, int, float, float],
                    camera: CameraModel, dt_s: float) -> Looming:
        """The corridor's expansion; its region, when it looms, is every cell it explains.

        A frame-wide looming is a rigid expansion: the cells must *move* as it predicts (within
        half the predicted flow, plus a quarter pixel), not merely lie within the fit's noise.
        Traffic coming down a road toward a static camera expands about the road's vanishing
        point, but the still background between the cars does not follow it.
        """
        s = self.settings
        inside = self._in_corridor(pts, grid, camera) & (wts > 0)
        if int(inside.sum()) < s.min_cells:
            inside = wts > 0
        fit = fit_affine_flow(pts[inside], vec[inside], weights=None if self._uniform else wts[inside])
        if fit is None:
            return Looming.invalid("degenerate flow cells")
        inlier_frac = _weighted_mean(fit.inliers, wts[inside])
        sel = explained = inside
        if inlier_frac >= s.frame_inlier_frac and fit.ttc_frames * dt_s < s.looming_ttc_s:
            # The region the expansion explains, over the whole frame (a wall wider than the corridor).
            explained, speed = _moves_with(fit, pts, vec, wts)
            # Judged where the expansion predicts real motion: near its centre any still cell fits.
            judged = inside & (speed >= 0.4)
            if np.count_nonzero(judged) < s.min_cells // 2:
                judged = inside
            inlier_frac = min(inlier_frac, _weighted_mean(explained[judged], wts[judged]))
            sel = _component_through(explained, grid, np.flatnonzero(inside))
            # Where the expansion predicts real motion, a still cell misses the tolerance above.
            judged_around = (wts > 0) & (speed >= s.surround_min_flow_px)
        out = self._looming_of(fit, sel, pts, inlier_frac, dt_s, grid, "frame", "frame-wide",
                               min_inlier_frac=s.frame_inlier_frac)
        if out.source == "frame":
            from dataclasses import replace

            arc = self._open_arc(pts[judged_around], explained[judged_around], out.foe)
            if s.max_open_arc_deg < 360.0 and arc >= s.max_open_arc_deg:
                return replace(out, source="", why=f"{out.why}; {_passing(out.foe, arc)}")
            out = replace(out, columns=_column_runs(explained, grid))  # every part of the plane, gaps between
        return out

    def _open_arc(self, cells: np.ndarray, holds: np.ndarray, foe: tuple[float, float] | None) -> float:
        """:func:`open_arc_deg` of ``cells`` ``(N, 2)`` about ``foe`` (360 without one); kept in ``debug``."""
        arc = 360.0 if foe is None else open_arc_deg(cells - np.asarray(foe), holds)
        self.debug["open_arc_deg"] = arc
        return arc

    def _region(self, pts: np.ndarray, vec: np.ndarray, wts: np.ndarray, grid: tuple[int, int, float, float],
                camera: CameraModel, dt_s: float, frame_divergence: float) -> Looming | None:
        """The largest expanding group of cells in the corridor, fitted on its own.

        The group must expand clearly faster than the frame as a whole (``region_contrast``
        times): a part of the view approaching, not a noisy patch of one coherent expansion
        (whose frame-wide TTC stands).
        """
        import cv2

        s = self.settings
        gh, gw, cw, ch = grid
        f = cv2.blur(vec.reshape(gh, gw, 2).astype(np.float32), (3, 3))
        # Central differences (one-sided at the border), in 1/frame.
        dudx = np.zeros((gh, gw), np.float32)
        dvdy = np.zeros((gh, gw), np.float32)
        dudx[:, 1:-1] = (f[:, 2:, 0] - f[:, :-2, 0]) / (2.0 * cw)
        dvdy[1:-1, :] = (f[2:, :, 1] - f[:-2, :, 1]) / (2.0 * ch)
        div = dudx + dvdy
        limit_frames = s.looming_ttc_s / dt_s
        expanding = (div > 2.0 / limit_frames) & (wts.reshape(gh, gw) > 0)
        min_cells = max(6, s.region_min_frac * gh * gw)
        in_corridor = self._in_corridor(pts, grid, camera).reshape(gh, gw)
        if np.count_nonzero(expanding) < min_cells or not np.any(expanding & in_corridor):
            return None  # the common case: nothing in the corridor expands fast enough
        n, labels, stats, _ = cv2.connectedComponentsWithStats(expanding.astype(np.uint8), connectivity=4)
        touching = np.unique(labels[in_corridor & expanding])
        touching = touching[touching > 0]
        if not len(touching):
            return None
        best = int(touching[np.argmax(stats[touching, cv2.CC_STAT_AREA])])
        if stats[best, cv2.CC_STAT_AREA] < min_cells:
            return None
        part = labels == best
        # An approaching surface grows in both directions; the trailing edge of something sliding
        # across a still background "expands" along its motion only (checked before fitting).
        sx, sy = float(dudx[part].mean()), float(dvdy[part].mean())
        if min(sx, sy) < s.min_isotropy * max(sx, sy):
            return None
        sel = part.ravel()
        fit = fit_affine_flow(pts[sel], vec[sel], weights=None if self._uniform else wts[sel])
        if fit is None:
            return None
        inlier_frac = _weighted_mean(fit.inliers, wts[sel])
        out = self._looming_of(fit, sel, pts, inlier_frac, dt_s, grid, "region", "expanding region")
        if out.source != "region" or out.ttc_s >= s.looming_ttc_s or out.region is None or out.foe is None:
            return None
        if fit.divergence < s.region_contrast * max(frame_divergence, 0.0):
            return None
        # One surface expanding explains its cells to within a fraction of the expansion flow at
        # its edge; the boundary between something sliding and the still background does not.
        if fit.sigma_px > s.region_max_residual * 0.5 * fit.divergence * math.sqrt(np.count_nonzero(sel) * cw * ch / math.pi):
            return None
        # An approaching surface grows in both directions; the trailing edge of something sliding
        # across a still background "expands" along its motion only.
        sx, sy = float(fit.A[0, 0]), float(fit.A[1, 1])
        if min(sx, sy) < s.min_isotropy * max(sx, sy):
            return None
        # Something on a collision course expands about a point inside its own image (constant
        # bearing); expansion centred outside it is an object passing by, or rotation flow.
        rx0, ry0, rx1, ry1 = out.region
        mx, my = s.foe_margin_frac * (rx1 - rx0), s.foe_margin_frac * (ry1 - ry0)
        if not (rx0 - mx <= out.foe[0] <= rx1 + mx and ry0 - my <= out.foe[1] <= ry1 + my):
            return None
        # ... and what moves with the region's expansion surrounds that point, not merely its box.
        explained, speed = _moves_with(fit, pts, vec, wts)
        judged = (wts > 0) & (speed >= s.surround_min_flow_px)
        if s.max_open_arc_deg < 360.0 and self._open_arc(pts[judged], explained[judged], out.foe) >= s.max_open_arc_deg:
            return None
        return out


def open_arc_deg(offsets: np.ndarray, holds: np.ndarray, *, sectors: int = 12, nearest: int = 3) -> float:
    """The widest arc (degrees) about a point in which the nearest cells do not belong to the surface.

    ``offsets`` ``(N, 2)`` are cells relative to the point (pixels), ``holds`` ``(N,)`` whether
    each belongs to the surface.  The directions are binned into ``sectors`` equal sectors; a
    sector holds when at least half of its ``nearest`` cells closest to the point do.  A sector
    with no cell at all (outside the image) is open.  The result is the longest circular run
    of open sectors, in degrees: 0 when the surface surrounds the point, at least 180 when the
    point surely lies outside the surface (beside it, or beyond its edge), 360 with no cell.

    Examples
    --------
    A ring of cells around the point; the surface all around it, then only below it.

    >>> import numpy as np
    >>> t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    >>> ring = 30.0 * np.column_stack([np.cos(t), np.sin(t)])
    >>> open_arc_deg(ring, np.ones(48, bool)), open_arc_deg(ring, ring[:, 1] > 0)
    (0.0, 180.0)
    """
    q = np.asarray(offsets, np.float64)
    flags = np.asarray(holds, bool)
    if not len(q):
        return 360.0
    sector = np.floor((np.arctan2(q[:, 1], q[:, 0]) + math.pi) / (2 * math.pi) * sectors).astype(int) % sectors
    order = np.lexsort((np.hypot(q[:, 0], q[:, 1]), sector))
    sector, flags = sector[order], flags[order]
    first = np.searchsorted(sector, np.arange(sectors))  # where each sector's run starts
    rank = np.arange(len(sector)) - first[sector]
    near = rank < nearest
    total = np.bincount(sector[near], minlength=sectors)
    held = np.bincount(sector[near], weights=flags[near].astype(np.float64), minlength=sectors)
    is_open = ~((total > 0) & (2.0 * held >= total))
    if not is_open.any():
        return 0.0
    if is_open.all():
        return 360.0
    run = best = 0
    for flag in np.concatenate([is_open, is_open]):
        run = run + 1 if flag else 0
        best = max(best, run)
    return float(best * 360.0 / sectors)


def _moves_with(fit: AffineFlowFit, pts: np.ndarray, vec: np.ndarray, wts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which cells move as ``fit`` predicts (within half the predicted flow plus a quarter pixel), and that flow's length."""
    p = fit.predict(pts)
    e = vec - p
    err = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1])
    speed = np.sqrt(p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1])
    return (err <= 0.5 * speed + 0.25) & (wts > 0), speed


def _passing(foe: tuple[float, float] | None, arc_deg: float) -> str:
    where = "none" if foe is None else f"({foe[0]:.0f}, {foe[1]:.0f})"
    return (f"not a collision course: the expanding surface leaves a {arc_deg:.0f} deg arc around its FOE {where} "
            "(motion past the camera)")


def _column_runs(cells: np.ndarray, grid: tuple[int, int, float, float], *,
                 min_frac: float = 0.3) -> tuple[tuple[float, float], ...]:
    """``(x0, x1)`` pixel ranges of the runs of grid columns where at least ``min_frac`` of the cells are set."""
    gh, gw, cw, _ = grid
    full = cells.reshape(gh, gw).mean(axis=0) >= min_frac
    runs, start = [], None
    for c in range(gw + 1):
        on = c < gw and bool(full[c])
        if on and start is None:
            start = c
        elif not on and start is not None:
            runs.append((start * cw, (c * cw) - 1.0))
            start = None
    return tuple(runs)


def _weighted_mean(flags: np.ndarray, weights: np.ndarray) -> float:
    total = float(weights.sum())
    return float(np.dot(flags, weights)) / total if total > 0 else 0.0


def _component_through(cells: np.ndarray, grid: tuple[int, int, float, float], seeds: np.ndarray) -> np.ndarray:
    """The connected groups of ``cells`` (flat bool over the grid) that contain any of ``seeds``."""
    import cv2

    gh, gw = grid[0], grid[1]
    m = cells.reshape(gh, gw).astype(np.uint8)
    n, labels = cv2.connectedComponents(m, connectivity=8)
    flat = labels.ravel()
    keep = np.unique(flat[seeds][flat[seeds] > 0])
    if not len(keep):
        return cells
    return np.isin(flat, keep) & cells


def looming_detection(looming: Looming, shape: tuple[int, int], *, ttc_s: float, min_confidence: float,
                      existing: Detections | None = None) -> Detections | None:
    """A ``"looming"`` detection for a short, confident :class:`Looming`, or None.

    ``shape`` is ``(H, W)``.  None also when ``existing`` already holds a looming detection
    covering most of the region (the residual detector's FOE-based one).
    """
    if not (looming.valid and looming.region is not None and looming.source
            and looming.ttc_s < ttc_s and looming.confidence >= min_confidence):
        return None
    h, w = shape
    x0, y0, x1, y1 = looming.region
    box = np.array([[max(0.0, x0), max(0.0, y0), min(w - 1.0, x1), min(h - 1.0, y1)]], np.float32)
    if existing is not None and len(existing):
        from flowavoid.evaluation.metrics import box_iou

        loom = existing.filter([k == "looming" for k in existing.kinds])
        if len(loom) and float(box_iou(loom.xyxy, box).max()) > 0.5:
            return None
    mask = np.zeros((1, h, w), bool)
    bx = box[0].astype(int)
    mask[0, bx[1]:bx[3] + 1, bx[0]:bx[2] + 1] = True
    return Detections(box, np.array([looming.confidence], np.float32), mask, np.zeros((1, 2), np.float32),
                      kinds=("looming",), ttc_s=np.array([looming.ttc_s], np.float32))


def with_detection(dets: Detections, extra: Detections | None) -> Detections:
    """``dets`` followed by ``extra`` (masks and TTC kept where both have them)."""
    if extra is None or not len(extra):
        return dets
    if not len(dets):
        return extra if dets.masks is not None or extra.masks is None else extra.filter(np.ones(len(extra), bool))
    masks = None
    if dets.masks is not None and extra.masks is not None and dets.masks.shape[1:] == extra.masks.shape[1:]:
        masks = np.concatenate([dets.masks, extra.masks])
    ttc_a = dets.ttc_s if dets.ttc_s is not None else np.full(len(dets), np.inf, np.float32)
    ttc_b = extra.ttc_s if extra.ttc_s is not None else np.full(len(extra), np.inf, np.float32)
    flow_a = dets.flow if dets.flow is not None else np.zeros((len(dets), 2), np.float32)
    flow_b = extra.flow if extra.flow is not None else np.zeros((len(extra), 2), np.float32)
    return Detections(np.concatenate([dets.xyxy, extra.xyxy]), np.concatenate([dets.scores, extra.scores]), masks,
                      np.concatenate([flow_a, flow_b]), dets.kinds + extra.kinds, np.concatenate([ttc_a, ttc_b]))


def derotation_homography(camera: CameraModel, ego: EgoMotion | None = None,
                          rotation: np.ndarray | None = None) -> np.ndarray | None:
    """The image motion the camera's rotation alone causes (older to newer pixels), or None.

    From the gyro's ``rotation`` when there is one, else from an essential ego-motion model
    (whose matrix is its rotation part); a homography model is *not* used (its zoom is the
    looming signal).
    """
    if rotation is not None:
        from flowavoid.egomotion.models import rotation_homography

        return rotation_homography(np.asarray(rotation, np.float64), camera)
    if ego is not None and ego.valid and ego.model == "essential" and ego.matrix is not None:
        return np.asarray(ego.matrix, np.float64)
    return None


@dataclass(frozen=True)
class BaselinePair:
    """The flow from an older frame to the newest one, for :meth:`LoomingEstimator.estimate`.

    ``flow`` is at the newest frame's size, ``dt_s`` the seconds between the two frames,
    ``derotation`` the steps' rotation homographies composed (None when a step had none),
    ``steps`` how many frame steps it spans, ``mean_speed_mps`` the mean of the forward speeds
    reported over it (NaN where unknown).
    """

    flow: FlowField
    dt_s: float
    derotation: np.ndarray | None
    steps: int
    mean_speed_mps: float = math.nan


class LongBaseline:
    """Flow over a longer time than one frame step, to time slow expansions (``baseline_s``).

    The noise of a flow estimate (H.264 blocks, exposure changes, pixel noise) hardly depends
    on how far the image moved, while an approach's expansion grows with the time between the
    frames: timed over ``k`` steps, a slow approach's divergence stands ``k`` times higher
    above the noise.  Each :meth:`update` keeps the newest frame (at ``width`` pixels wide) and
    returns the flow from the newest kept frame at least ``baseline_s`` old (the oldest while
    there is none yet).  Derotation composes the per-step rotation homographies (newest on the
    left), so the gyro's rotation over the whole span is taken off.
    """

    def __init__(self, backend: Any, baseline_s: float, width: int = 0, max_frames: int = 64) -> None:
        self.backend = backend
        self.baseline_s = float(baseline_s)
        self.width = int(width)
        self.max_frames = int(max_frames)
        self._frames: list[tuple[np.ndarray, float, np.ndarray | None, float]] = []  # (image, time, step into it, speed)

    def reset(self) -> None:
        self._frames = []

    def _small(self, image: np.ndarray) -> np.ndarray:
        import cv2

        h, w = image.shape[:2]
        if self.width <= 0 or w <= self.width:
            return image
        return cv2.resize(image, (self.width, max(8, int(round(h * self.width / w)))), interpolation=cv2.INTER_AREA)

    def update(self, image: np.ndarray, timestamp_s: float, step: np.ndarray | None,
               speed_mps: float = math.nan) -> BaselinePair | None:
        """Add the newest frame (``step``: the rotation homography from the previous one to it;
        ``speed_mps``: the forward speed reported with it)."""
        frames = self._frames
        frames.append((self._small(image), float(timestamp_s), None if step is None else np.asarray(step, np.float64),
                       float(speed_mps)))
        if len(frames) < 2:
            return None
        old = [i for i, f in enumerate(frames[:-1]) if timestamp_s - f[1] >= self.baseline_s - 1e-9]
        start = old[-1] if old else 0
        del frames[:start]
        if len(frames) > self.max_frames:
            del frames[:len(frames) - self.max_frames]
        older, newest = frames[0], frames[-1]
        H: np.ndarray | None = np.eye(3)
        for f in frames[1:]:
            H = None if H is None or f[2] is None else f[2] @ H
        flow = self._full_size(self.backend.compute(older[0], newest[0]), image.shape[:2])
        return BaselinePair(flow, newest[1] - older[1], H, len(frames) - 1, _mean_speed(frames))

    @staticmethod
    def _full_size(flow: FlowField, shape: tuple[int, int]) -> FlowField:
        import cv2

        h, w = shape
        fh, fw = flow.shape
        if (fh, fw) == (h, w):
            return flow
        big = cv2.resize(flow.flow, (w, h), interpolation=cv2.INTER_LINEAR)
        big[..., 0] *= w / fw
        big[..., 1] *= h / fh
        conf = None if flow.confidence is None else cv2.resize(flow.confidence, (w, h), interpolation=cv2.INTER_LINEAR)
        return FlowField(np.ascontiguousarray(big, np.float32), conf, flow.backend)


def _mean_speed(frames: list[tuple[np.ndarray, float, np.ndarray | None, float]]) -> float:
    """Time-weighted (trapezoid) mean of the frames' speeds over their span; NaN if any is unknown."""
    t = np.array([f[1] for f in frames])
    v = np.array([f[3] for f in frames])
    if len(frames) < 2 or not np.isfinite(v).all() or t[-1] <= t[0]:
        return math.nan
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)) / (t[-1] - t[0]))


def span_time_scale(span_speed_mps: float | None, speed_mps: float | None, *, min_mps: float = 0.05) -> float:
    """How much longer than the span the drone needs, at its speed now, to cover the span's distance.

    An expansion timed over a span ``T`` measures the distance flown in it, ``d = v_mean T``,
    against the distance left: ``tau = Z / d`` spans.  The time to contact *at the speed now*
    is ``Z / v_now = tau * T * v_mean / v_now``: a drone that sped up toward a wall during the
    span meets it sooner than the span's mean says (and one that stopped, never).  Returns
    ``v_mean / v_now`` (at most 20); 1 when either speed is unknown or the drone barely moved
    during the span (an expansion then comes from something approaching it, not from its own
    motion).

    Examples
    --------
    >>> span_time_scale(0.2, 0.4), span_time_scale(0.4, 0.2), span_time_scale(0.01, 0.4), span_time_scale(None, 0.4)
    (0.5, 2.0, 1.0, 1.0)
    """
    if span_speed_mps is None or speed_mps is None or not (math.isfinite(span_speed_mps) and math.isfinite(speed_mps)):
        return 1.0
    if span_speed_mps < min_mps:
        return 1.0
    return float(min(20.0, span_speed_mps / max(speed_mps, span_speed_mps / 20.0)))

