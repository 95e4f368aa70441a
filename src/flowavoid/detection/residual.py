"""Moving-camera detection on residual flow: anything that moves independently, and anything looming.

Per frame pair:

1. **Residual.**  Subtract the flow the camera explains.  With a homography (rotating camera or
   distant scene) the residual is ``flow - H-flow``.  With the essential model (translation), a
   static point's derotated flow lies on the line through the focus of expansion whatever its
   depth, so the score is the part of the flow that *violates* that: the component perpendicular
   to the FOE line, plus any flow toward the FOE.  Parallax of static structure scores zero.
2. **Adaptive threshold.**  Relative to the frame's residual statistics: the largest of a floor
   in pixels, ``median + k * MAD`` and (optionally) Otsu.  A frame where most pixels exceed it is
   a frame-wide change (a lighting step, an ego-motion failure), reported, not detected.
3. **Low-cost image analysis.**  Morphology scaled to the resolution, connected components, a
   minimum area, and components much smaller than the largest dropped.
4. **Clustering.**  Components whose residual flow is bimodal are split by k-means on
   (position, flow), so two objects moving differently stay two detections.
5. **Appearance completion.**  Motion finds the moving *parts* of an object; a colour model
   learnt from the motion seeds (foreground) and the quiet background, integrated over time, plus
   an edge-aware (guided) filter completes the mask around each seed.
6. **Temporal integration.**  The previous frame's object probability is carried along the flow
   and decays, so an object that pauses is not lost at once.
7. **Looming.**  With an FOE, the time to contact of static structure is
   ``tau = |x - FOE| / radial flow`` frames; regions in the central field whose tau is short
   become ``"looming"`` detections (a pole straight ahead is a threat before it fills the view).

Everything runs at the processing resolution on one thread; see BENCHMARKS.md for the cost of
each step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import numpy as np
from pydantic import Field

from flowavoid.detection.base import DETECTORS, Detector, DetectorInput
from flowavoid.egomotion.models import homography_flow
from flowavoid.errors import ShapeError
from flowavoid.settings import Settings, tunable
from flowavoid.types import Detections, EgoMotion

__all__ = ["ResidualDetector", "residual_score", "robust_threshold", "robust_sigma", "texture_strength"]


class _FoeOffsets:
    """Per-detector memo of :func:`foe_radial` for the last ``(foe, h, w)``.

    Scoring and looming ask for the same FOE within a frame; the memo belongs to one detector
    instance, so two pipelines in one process (or thread) never read each other's state.
    """

    def __init__(self) -> None:
        self._key: tuple[float, float, int, int] | None = None
        self._value: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __call__(self, foe: tuple[float, float], h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = (float(foe[0]), float(foe[1]), h, w)
        if self._value is None or self._key != key:
            self._key, self._value = key, foe_radial(foe, h, w)
        return self._value


def foe_radial(foe: tuple[float, float], h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offsets of every pixel from the FOE, ``(rx, ry, |r|)`` float32 ``(H, W)`` (|r| >= 1e-3).

    The arrays are read-only (``rx`` and ``ry`` are broadcast views).

    Examples
    --------
    >>> rx, ry, rn = foe_radial((2.0, 1.0), 3, 5)
    >>> float(rx[0, 0]), float(ry[0, 0]), round(float(rn[1, 2]), 3)
    (-2.0, -1.0, 0.001)
    """
    xs = np.arange(w, dtype=np.float32) - np.float32(foe[0])
    ys = np.arange(h, dtype=np.float32) - np.float32(foe[1])
    rx = np.broadcast_to(xs[None, :], (h, w))
    ry = np.broadcast_to(ys[:, None], (h, w))
    rn = np.sqrt(rx * rx + ry * ry) + 1e-3
    rn.flags.writeable = False
    return rx, ry, rn


def residual_score(flow: np.ndarray, ego: EgoMotion | None, *, relative_error: float = 0.0,
                   offsets: Callable[[tuple[float, float], int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = foe_radial,
                   ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Independent-motion evidence per pixel.

    ``relative_error`` is the flow's error in proportion to its own size, for the translation
    model: that fraction of the FOE-consistent flow is allowed before a pixel counts as violating
    it (a close tree flowing 8 px/frame with a 5 % direction error is off its FOE line by 0.4 px;
    under a homography the background flows alike everywhere and the absolute threshold serves).

    Returns
    -------
    score:
        ``(H, W)`` float32 pixels: how far the flow departs from what the camera explains.
    residual:
        ``(H, W, 2)`` float32 residual flow (flow minus background flow; for the essential
        model, minus the rotational part and the FOE-consistent part), or None.
    translational:
        ``(H, W, 2)`` float32 derotated flow when the essential model has an FOE (for looming),
        else None.

    Notes
    -----
    A static point's translational flow lies on the line through it and the FOE whatever its
    depth (Longuet-Higgins & Prazdny, "The interpretation of a moving retinal image", Proc. R.
    Soc. B 1980); the perpendicular part is the plane + parallax residual of Irani & Anandan,
    "A unified approach to moving object detection in 2D and 3D scenes", PAMI 1998.

    Examples
    --------
    Forward flight: every static pixel flows away from the FOE (here the image centre), at any
    speed, so nothing scores; a patch moving sideways scores its sideways speed.

    >>> import numpy as np
    >>> from flowavoid.types import EgoMotion
    >>> ys, xs = np.mgrid[0:48, 0:64].astype(np.float32)
    >>> zoom = np.dstack([(xs - 31.5) * 0.05, (ys - 23.5) * 0.05]).astype(np.float32)
    >>> ego = EgoMotion(model="essential", matrix=np.eye(3), foe=(31.5, 23.5), valid=True)
    >>> score, _, _ = residual_score(zoom, ego)
    >>> float(score.max()) < 1e-3
    True
    >>> zoom[22:26, 50:54, 1] += 2.0  # right of the FOE, moving down: across its FOE line
    >>> score, _, _ = residual_score(zoom, ego)
    >>> round(float(score[24, 52]), 2)
    2.0
    """
    h, w = flow.shape[:2]
    if ego is None or not ego.valid or ego.matrix is None:
        # Static camera (or no estimate): the flow itself is the evidence.
        mag = np.sqrt(flow[..., 0] ** 2 + flow[..., 1] ** 2)
        return mag, flow, None
    bg = homography_flow(ego.matrix, (h, w))
    derot = flow - bg
    if ego.model != "essential" or ego.foe is None:
        return np.sqrt(derot[..., 0] ** 2 + derot[..., 1] ** 2), derot, None
    rx, ry, rn = offsets(ego.foe, h, w)
    ux, uy = rx / rn, ry / rn
    along = derot[..., 0] * ux + derot[..., 1] * uy
    sign = 1.0
    if ego.translation is not None and ego.translation[2] < 0:
        sign = -1.0  # flying backwards: static flow contracts toward the FOE
    perp = derot[..., 0] * (-uy) + derot[..., 1] * ux
    wrong_way = np.maximum(0.0, -sign * along)
    score = np.abs(perp) + wrong_way
    residual = np.empty_like(derot)
    consistent = np.maximum(0.0, sign * along)
    residual[..., 0] = derot[..., 0] - consistent * ux
    residual[..., 1] = derot[..., 1] - consistent * uy
    if relative_error > 0:
        ex, ey = flow[..., 0] - residual[..., 0], flow[..., 1] - residual[..., 1]
        score = np.maximum(0.0, score - relative_error * np.sqrt(ex * ex + ey * ey))
    return score.astype(np.float32), residual, derot


def robust_threshold(score: np.ndarray, *, k_mad: float, floor_px: float, use_otsu: bool,
                     sample_step: int = 3, quiet: np.ndarray | None = None) -> tuple[float, dict[str, float]]:
    """``max(floor, median + k * MAD, Otsu)`` of ``score`` (sampled every ``sample_step`` px).

    ``quiet`` (bool, same shape) restricts the statistics to pixels known to be background
    (for example those the background motion explains photometrically), so that flow bleeding
    around large movers does not inflate the noise estimate.
    """
    import cv2

    sample = score[::sample_step, ::sample_step]
    if quiet is not None:
        q = quiet[::sample_step, ::sample_step]
        if np.count_nonzero(q) >= 0.1 * q.size:
            sample = sample[q]
    med = float(np.median(sample))
    mad = float(np.median(np.abs(sample - med))) * 1.4826
    parts = {"median": med, "mad": mad, "floor": floor_px, "mad_threshold": med + k_mad * mad}
    thr = max(floor_px, med + k_mad * mad)
    if use_otsu:
        top = float(np.percentile(sample, 99.5)) + 1e-6
        scaled = np.clip(sample * (255.0 / top), 0, 255).astype(np.uint8)
        t, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        parts["otsu"] = float(t) * top / 255.0
        thr = max(thr, parts["otsu"])
    parts["threshold"] = thr
    return thr, parts


def texture_strength(gray: np.ndarray, window: int) -> np.ndarray:
    """Where flow can be measured: the square root of the structure tensor's smaller eigenvalue.

    ``(H, W)`` float32, in gray levels per pixel: the weaker of the two gradient directions
    (RMS over a ``window`` x ``window`` box).  A flat patch (sky, a blank wall) scores 0 and a
    straight edge or a smooth gradient scores near 0 as well: along it, motion has no signal
    (the aperture problem), and a brightness change (auto-exposure) on a gradient passes for
    motion across it.  Corners and texture score high.

    Method: Shi & Tomasi, "Good features to track", CVPR 1994 (the smaller eigenvalue).

    >>> import numpy as np
    >>> ramp = np.tile(np.arange(64, dtype=np.float32), (64, 1))  # 1 gray level / px, one direction
    >>> float(texture_strength(ramp, 5)[32, 32])
    0.0
    >>> stripes = (np.indices((64, 64)).sum(axis=0) // 4 % 2 * 40).astype(np.float32)  # diagonal: one direction
    >>> round(float(texture_strength(stripes, 5)[30, 30]), 3)
    0.0
    >>> checks = ((np.indices((64, 64)) // 4).sum(axis=0) % 2 * 40).astype(np.float32)
    >>> bool(texture_strength(checks, 5)[30, 30] > 5)
    True
    """
    import cv2

    g = gray.astype(np.float32, copy=False)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)  # central differences
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
    size = (window, window)
    a = cv2.boxFilter(gx * gx, -1, size)
    c = cv2.boxFilter(gy * gy, -1, size)
    b = cv2.boxFilter(gx * gy, -1, size)
    half = 0.5 * (a - c)
    smaller = 0.5 * (a + c) - np.sqrt(half * half + b * b)
    return np.sqrt(np.maximum(smaller, 0.0))


def robust_sigma(values: np.ndarray, *, sample_step: int = 3) -> float:
    """``1.4826 * MAD`` of ``values`` (sampled every ``sample_step`` px): a noise level outliers do not move.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.random.default_rng(0).normal(0.0, 2.0, (300, 300))
    >>> x[:30] = 100.0  # a tenth of the frame is an object: the estimate barely moves
    >>> round(robust_sigma(x), 1)
    2.2
    """
    sample = values[::sample_step, ::sample_step]
    med = float(np.median(sample))
    return 1.4826 * float(np.median(np.abs(sample - med)))


class _ColorModel:
    """Foreground / background colour histograms in a coarse Lab cube, integrated over time."""

    def __init__(self, bins: int, memory: float) -> None:
        self.bins = bins
        self.memory = memory
        self.fg: np.ndarray | None = None
        self.bg: np.ndarray | None = None

    def reset(self) -> None:
        self.fg = self.bg = None

    def quantise(self, image_bgr: np.ndarray) -> np.ndarray:
        import cv2

        lab = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2Lab)
        shift = 8 - int(math.log2(self.bins))
        q = lab >> np.uint8(shift)
        return (q[..., 0].astype(np.int32) * self.bins + q[..., 1]) * self.bins + q[..., 2]

    def update(self, codes: np.ndarray, fg: np.ndarray, bg: np.ndarray) -> None:
        n = self.bins ** 3
        hf = np.bincount(codes[fg], minlength=n).astype(np.float32)
        hb = np.bincount(codes[bg], minlength=n).astype(np.float32)
        hf /= hf.sum() + 1e-6
        hb /= hb.sum() + 1e-6
        if self.fg is None or self.bg is None:
            self.fg, self.bg = hf, hb
        else:
            m = self.memory
            self.fg = m * self.fg + (1 - m) * hf
            self.bg = m * self.bg + (1 - m) * hb

    def probability(self, codes: np.ndarray) -> np.ndarray:
        assert self.fg is not None and self.bg is not None
        lut = (self.fg + 1e-4) / (self.fg + self.bg + 2e-4)
        return lut[codes].astype(np.float32)


@DETECTORS.register("residual")
class ResidualDetector(Detector):
    """Independently moving objects (and looming obstacles) from ego-motion-compensated flow."""

    summary = "residual flow after ego-motion, adaptive threshold, components, clustering, colour completion, looming"
    needs = "dense"

    class Settings(Settings):
        work_scale: float = Field(0.75, gt=0.1, le=1.0, description="analyse the flow at this fraction of the processing resolution (DIS's own output is this coarse); masks and boxes come back at full size")
        relative_flow_error: float = tunable(0.15, low=0.05, high=0.4, ge=0, le=1, description="translation model: allow this fraction of the FOE-consistent flow as error before a pixel violates it")
        blur_sigma_frac: float = Field(0.004, ge=0, le=0.05, description="Gaussian blur of the score, sigma as a fraction of the width")
        k_mad: float = tunable(2.0, low=1.0, high=6.0, ge=0, le=50, description="threshold = median + k * MAD of the score (at least)")
        floor_px: float = tunable(0.4, low=0.2, high=1.2, ge=0, description="threshold never below this many pixels per frame")
        otsu: bool = Field(False, description="threshold at least Otsu's split of the score")
        photometric: bool = Field(True, description="keep only pixels whose own flow explains the next frame better than the background motion does (rejects flow bleeding into textureless surroundings)")
        photometric_margin: float = tunable(2.0, low=0.5, high=5.0, ge=0, description="gray levels by which the background hypothesis must be worse")
        photometric_window_frac: float = Field(0.02, ge=0, le=0.2, description="window over which photometric errors are averaged, fraction of the width")
        background_model: Literal["off", "and", "both", "or"] = Field("both", description="a background image while the camera holds still: 'and' keeps flow evidence only where the frame differs from it (pixel-precise masks), 'both' adds differences with weak flow support (slow movers), 'or' adds every difference")
        background_weak_flow: float = Field(0.15, ge=0, le=1, description="'both': flow support needed, as a fraction of the flow threshold")
        background_memory: float = Field(0.9, ge=0, lt=1, description="background image memory per frame")
        background_k: float = Field(4.0, gt=0, description="a pixel differs from the background by more than k robust standard deviations")
        background_min_gray: float = Field(12.0, ge=0, description="... and by at least this many gray levels")
        background_reset_frames: int = Field(3, ge=1, description="consecutive moving frames that discard the background image")
        background_static_px: float = Field(0.5, ge=0, description="the camera counts as static while its motion moves the image by less than this (median over the frame)")
        background_warmup_frames: int = Field(20, ge=1, description="static frames before the background image is used")
        shadows: bool = Field(True, description="pixels darker than the background by a common factor in every channel are cast shadows, not objects")
        shadow_min_ratio: float = Field(0.4, gt=0, lt=1, description="darkest shadow, as a fraction of the background's brightness")
        shadow_max_ratio: float = Field(0.92, gt=0, le=1, description="lightest shadow")
        shadow_chroma_tolerance: float = Field(0.12, ge=0, description="largest spread of the per-channel ratios in a shadow")
        quiet_statistics: bool = Field(True, description="estimate the residual noise only where the background motion explains the image")
        fill_holes: bool = Field(True, description="fill holes inside detected components (uniform object interiors)")
        max_foreground_frac: float = Field(0.5, gt=0, le=1, description="more of the frame above threshold: a frame-wide change, no detections")
        morph_frac: float = tunable(0.0125, low=0.004, high=0.03, ge=0, le=0.1, description="opening kernel as a fraction of the width (closing is twice this)")
        min_area_frac: float = tunable(0.002, low=0.0005, high=0.008, log=True, ge=0, le=1, description="smallest detection, fraction of the frame area")
        keep_frac: float = tunable(0.1, low=0.02, high=0.3, ge=0, le=1, description="drop components smaller than this fraction of the largest")
        split_motions: bool = Field(True, description="split components whose residual flow is bimodal (k-means on position + flow)")
        split_min_separation_px: float = Field(3.0, ge=0, description="two motion clusters at least this far apart (px/frame) are two objects")
        color: bool = Field(False, description="complete masks from a colour model seeded by motion")
        color_bins: Literal[4, 8, 16] = Field(8, description="Lab histogram bins per channel")
        color_memory: float = Field(0.7, ge=0, lt=1, description="colour model memory per frame (temporal integration)")
        color_min_posterior: float = Field(0.6, gt=0.5, le=1, description="colour completion adds a pixel whose colour is at least this likely foreground")
        roi_margin_frac: float = Field(0.3, ge=0, le=2, description="colour completion only within the seed's box grown by this fraction")
        guided_radius_frac: float = Field(0.0125, ge=0, le=0.1, description="guided-filter radius as a fraction of the width (0 = off)")
        guided_eps: float = Field(0.01, gt=0, description="guided-filter regularisation")
        temporal_decay: float = Field(0.0, ge=0, lt=1, description="carry the previous mask along the flow with this weight (0 = off)")
        looming: bool = Field(True, description="report static obstacles with a short time to contact (needs an FOE)")
        looming_ttc_s: float = Field(3.0, gt=0, description="looming when the time to contact is below this (seconds, from the frames' timestamps)")
        looming_central_frac: float = Field(0.5, gt=0, le=1, description="looming only within this central fraction of the frame")
        looming_min_flow_px: float = Field(0.5, ge=0, description="radial flow below this is too small to time")
        looming_min_texture: float = Field(0.0, ge=0, description="... and only where the image has texture to measure flow on: the structure tensor's smaller eigenvalue, RMS, in gray levels per pixel (texture_strength); flat sky, blank surfaces and smooth gradients, where a brightness change passes for expansion, are then never timed (0 = off; 1.0 in the default preset, with the near-field settings it needs: alone it removed 9 in 10 false short times to contact under the tello profile, but the threat planner then flew faster and collided more on simulator tuning seeds, 17 against 5 collisions in 108 episodes; with the near-field memory taking the frame-wide looming's undeclared readings, 2 against 5 in 72)")
        looming_texture_gate: Literal["pixel", "region"] = Field("pixel", description="where looming_min_texture applies: to every pixel ('pixel': a smooth object keeps only its textured rim, which the opening may remove) or to each looming region ('region': a region is kept when looming_min_textured_frac of it has texture, and timed on those pixels). 'pixel' in the default preset: on simulator tuning seeds 'region' timed more of the approaches (crossing, thrown_ball, park at seeds 6-7, straight pilot: TTC coverage 0.28 -> 0.41, static obstacles 0.10 -> 0.37; no gate 0.44) but let more false looming through under tello (straight course, seeds 0-1: 0.063 -> 0.099 per frame) and in closed loop reached fewer goals (tello, seeds 6-9, 72 episodes: 5 -> 3 goals, 2 -> 3 collisions)")
        looming_min_textured_frac: float = Field(0.2, ge=0, le=1, description="with looming_texture_gate 'region': the textured fraction a looming region needs")
        looming_noise_k: float = Field(3.0, ge=0, le=50, description="... and radial flow below this many robust standard deviations of the flow's noise (measured across the FOE lines, where static structure has no flow) is noise, not expansion (compressed or noisy video)")

    def __init__(self, settings=None, **overrides) -> None:  # type: ignore[no-untyped-def]
        super().__init__(settings, **overrides)
        s = self.settings
        self._colors = _ColorModel(s.color_bins, s.color_memory)
        self._prev_prob: np.ndarray | None = None
        self._prev_flow: np.ndarray | None = None
        self._px = 1.0
        self._bg: np.ndarray | None = None
        self._bg_frames = 0
        self._moving_frames = 0
        self._offsets = _FoeOffsets()
        self._grids = _PixelGrid()
        self._motion_pts: tuple[tuple[int, int], np.ndarray] | None = None
        self.debug: dict = {}

    def reset(self) -> None:
        self._bg = None
        self._bg_frames = 0
        self._moving_frames = 0
        self._colors.reset()
        self._prev_prob = None
        self._prev_flow = None
        self.debug = {}

    # ------------------------------------------------------------------------------------
    def update(self, inp: DetectorInput) -> Detections:
        if inp.flow is None:
            raise ShapeError("residual detector: expected dense flow, got none")
        scale = self.settings.work_scale
        if scale >= 1.0:
            self._px = 1.0
            return self._update(inp)
        h, w = inp.flow.shape
        ws, hs = max(16, int(round(w * scale))), max(16, int(round(h * scale)))
        # Thresholds in pixels are given at the processing resolution: convert them.
        self._px = ws / w
        small = _scaled_input(inp, ws, hs)
        dets = self._update(small)
        return _upscaled(dets, (h, w), w / ws, h / hs)

    def _update(self, inp: DetectorInput) -> Detections:
        import cv2

        assert inp.flow is not None
        s = self.settings
        flow = inp.flow.flow
        h, w = flow.shape[:2]
        debug: dict = {}
        self.debug = debug
        ego = inp.ego
        if ego is not None and not ego.valid and ego.model != "none":
            debug["state"] = f"ego-motion invalid: {ego.reason}"
        score, residual, translational = residual_score(flow, ego if ego is not None and ego.valid else None,
                                                        relative_error=s.relative_flow_error, offsets=self._offsets)
        if inp.flow.confidence is not None:
            score = score * inp.flow.confidence
        sigma = s.blur_sigma_frac * w
        if sigma > 0.3:
            score = cv2.GaussianBlur(score, (0, 0), sigma)
        debug["score"] = score
        evidence = None
        if s.photometric and residual is not None:
            evidence = self._photometric(inp, flow, residual, h, w)
            debug["photometric"] = evidence
        quiet = evidence <= s.photometric_margin if (evidence is not None and s.quiet_statistics) else None
        thr, parts = robust_threshold(score, k_mad=s.k_mad, floor_px=s.floor_px * self._px, use_otsu=s.otsu, quiet=quiet)
        debug.update(parts)
        fg = (score > thr).astype(np.uint8)
        if evidence is not None:
            fg &= (evidence > s.photometric_margin).astype(np.uint8)
        if s.background_model != "off":
            fg = self._background(inp, ego, fg, h, w)
            debug["camera_static"] = self._bg is not None
        frac = float(fg.mean())
        debug["foreground_frac"] = frac
        if frac > s.max_foreground_frac:
            debug["state"] = f"frame-wide residual ({frac:.0%} of the frame): lighting change or ego-motion failure"
            self._prev_prob = None
            return self._looming_only(translational, ego, inp, h, w)
        k = max(1, int(round(s.morph_frac * w)))
        if k > 1:
            # Close first and fill: a uniform object passes the photometric test only along its
            # edges, a ring that closing joins and filling completes; then open away the specks.
            fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1)))
            if s.fill_holes:
                fg = _fill_binary_holes(fg)
            fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        prob = fg.astype(np.float32)
        if s.temporal_decay > 0 and self._prev_prob is not None and self._prev_flow is not None:
            carried = _carry(self._prev_prob, self._prev_flow, self._grids(*self._prev_prob.shape))
            prob = np.maximum(prob, s.temporal_decay * carried)
        labels, stats = self._components(prob > 0.5, h, w)
        if s.fill_holes and len(stats):
            labels = _fill_holes(labels, stats)
        if s.color and len(stats):
            prob = self._complete(inp.frame.image, prob, labels, stats, score, thr, h, w)
            labels, stats = self._components(prob > 0.5, h, w)
        self._prev_prob = prob
        self._prev_flow = flow
        dets = self._to_detections(labels, stats, score, thr, residual, h, w)
        if s.split_motions and len(dets) and residual is not None:
            dets = self._split(dets, residual)
        if len(dets):
            dets = _with_expansion_ttc(dets, flow if translational is None else translational, inp)
        looming = self._looming(translational, ego, inp, h, w, exclude=dets.union_mask((h, w)) if len(dets) else None)
        return _concat(dets, looming, (h, w))

    def _photometric(self, inp: DetectorInput, flow: np.ndarray, residual: np.ndarray, h: int, w: int) -> np.ndarray:
        """How much worse the background hypothesis explains frame t+1 than the pixel's own flow.

        Both hypotheses warp the next frame back: by the full flow (the pixel moves as measured)
        and by the background-consistent flow (``flow - residual``: the camera explains it).
        Where the background is textureless both errors are small and the pixel is not moving,
        however much the flow field bleeds there.
        """
        import cv2

        g0 = inp.frame.gray
        g1 = inp.next_frame.gray
        # A global gain / offset change (auto-exposure, flicker) explains nothing about motion:
        # match the next frame's brightness mean and spread to this one's first.
        m0, s0 = cv2.meanStdDev(g0)
        m1, s1 = cv2.meanStdDev(g1)
        gain = float(s0[0, 0]) / max(float(s1[0, 0]), 1e-3)
        g1 = cv2.convertScaleAbs(g1, alpha=gain, beta=float(m0[0, 0]) - gain * float(m1[0, 0]))
        gx, gy = self._grids(h, w)
        # 8-bit remaps and differences: the same test at a fraction of the float cost.
        own = cv2.remap(g1, gx + flow[..., 0], gy + flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        bx = gx + (flow[..., 0] - residual[..., 0])
        by = gy + (flow[..., 1] - residual[..., 1])
        bg = cv2.remap(g1, bx, by, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        k = max(3, int(round(self.settings.photometric_window_frac * w)) | 1)
        e_own = cv2.boxFilter(cv2.absdiff(g0, own), cv2.CV_32F, (k, k))
        e_bg = cv2.boxFilter(cv2.absdiff(g0, bg), cv2.CV_32F, (k, k))
        return e_bg - e_own

    def _background(self, inp: DetectorInput, ego: EgoMotion | None, fg: np.ndarray, h: int, w: int) -> np.ndarray:
        """Refine the flow evidence with a background image while the camera holds still.

        A hovering drone is a static camera, where the classic background image is the most
        precise evidence there is: the flow's blobs are cut to the pixels that differ from it.
        The model lives only while the camera is static (the ego-motion moves no image corner
        by more than ``background_static_px``); any camera motion discards it.
        """
        import cv2

        s = self.settings
        img = inp.frame.image.astype(np.float32)
        if self._motion_pts is None or self._motion_pts[0] != (w, h):
            self._motion_pts = ((w, h), _motion_grid(w, h))
        static = ego is not None and ego.valid and \
            _max_corner_motion(ego, w, h, self._motion_pts[1]) < s.background_static_px * self._px
        # One noisy ego-motion estimate must not throw the model away: it goes after a few
        # consecutive moving frames (and is not used during them).
        self._moving_frames = 0 if static else self._moving_frames + 1
        if self._moving_frames >= s.background_reset_frames:
            self._bg = None
            self._bg_frames = 0
        if not static:
            return fg
        if self._bg is None or self._bg.shape != img.shape:
            self._bg = img.copy()
            self._bg_frames = 0
        out = fg
        if self._bg_frames >= s.background_warmup_frames:
            g0 = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            gb = cv2.cvtColor(self._bg, cv2.COLOR_BGR2GRAY)
            m0, s0 = cv2.meanStdDev(g0)
            mb, sb = cv2.meanStdDev(gb)
            gain = float(s0[0, 0]) / max(float(sb[0, 0]), 1e-3)
            diff = np.abs(g0 - (gb * gain + (float(m0[0, 0]) - gain * float(mb[0, 0]))))
            sample = diff[::2, ::2]
            med = float(np.median(sample))
            sigma = 1.4826 * float(np.median(np.abs(sample - med)))
            differs = diff > max(s.background_min_gray, med + s.background_k * sigma)
            if s.shadows:
                shadow = _illumination_change(img, self._bg, g0, gb, s.shadow_min_ratio, s.shadow_max_ratio,
                                              s.shadow_chroma_tolerance, max(3, int(round(0.02 * w)) | 1))
                differs &= ~shadow
                self.debug["shadow_frac"] = float(shadow.mean())
            differs = differs.astype(np.uint8)
            self.debug["background_diff"] = diff
            k = max(3, int(round(0.01 * w)) | 1)
            if s.background_model == "and":
                out = fg & cv2.dilate(differs, np.ones((k, k), np.uint8))
            elif s.background_model == "both":
                # Flow evidence cut to the changed pixels, plus changed pixels with weak flow
                # support (slow, distant movers whose flow stays under the threshold).
                weak = (self.debug["score"] > s.background_weak_flow * self.debug["threshold"]).astype(np.uint8)
                out = (fg & cv2.dilate(differs, np.ones((k, k), np.uint8))) | (
                    cv2.morphologyEx(differs, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) & weak)
            else:
                out = fg | cv2.morphologyEx(differs, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        # Learn the background: during the warm-up everywhere (movers pass through and fade),
        # then where nothing moves, and ten times slower under detections (so that a false
        # detection cannot freeze a ghost into the model).
        m = s.background_memory
        if self._bg_frames < s.background_warmup_frames:
            rate = np.float32(1 - m)
        else:
            quiet = cv2.dilate(out, np.ones((5, 5), np.uint8)) == 0
            rate = np.where(quiet, 1 - m, (1 - m) / 10).astype(np.float32)[..., None]
        self._bg += rate * (img - self._bg)
        self._bg_frames += 1
        return out

    # ------------------------------------------------------------------------------------
    def _components(self, mask: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        if n <= 1:
            return labels, np.zeros((0, 5), np.int32)
        areas = stats[1:, cv2.CC_STAT_AREA]
        min_area = self.settings.min_area_frac * h * w
        keep = (areas >= min_area) & (areas >= self.settings.keep_frac * areas.max())
        ids = np.nonzero(keep)[0] + 1
        remap = np.zeros(n, np.int32)
        remap[ids] = np.arange(1, len(ids) + 1)
        return remap[labels], stats[ids]

    def _complete(self, image: np.ndarray, prob: np.ndarray, labels: np.ndarray, stats: np.ndarray,
                  score: np.ndarray, thr: float, h: int, w: int) -> np.ndarray:
        import cv2

        s = self.settings
        seeds = labels > 0
        core = cv2.erode(seeds.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        if not core.any():
            core = seeds
        grow = max(3, int(round(0.05 * w)) | 1)
        far = cv2.dilate(seeds.astype(np.uint8), np.ones((grow, grow), np.uint8)) == 0
        codes = self._colors.quantise(image)
        self._colors.update(codes, core, far)
        color_p = self._colors.probability(codes)
        roi = np.zeros((h, w), bool)
        for x, y, bw, bh, _ in stats:
            mx, my = int(s.roi_margin_frac * bw), int(s.roi_margin_frac * bh)
            roi[max(0, y - my):min(h, y + bh + my), max(0, x - mx):min(w, x + bw + mx)] = True
        motion_p = np.clip(score / (2.0 * thr), 0.0, 1.0)
        motion_p = np.maximum(motion_p, prob)
        # Completion only adds: a pixel the motion found stays; a still pixel near the seed joins
        # when its colour says foreground.  (A weighted mean of the two could never let colour
        # alone pass the halfway mark, so a still part of an object would never be completed.)
        colour_only = np.where(color_p >= s.color_min_posterior, color_p, 0.0)
        combined = np.maximum(motion_p, colour_only) * roi
        r = int(round(s.guided_radius_frac * w))
        if r >= 1:
            combined = cv2.ximgproc.guidedFilter(image, combined.astype(np.float32), r, s.guided_eps)
        return combined.astype(np.float32)

    def _to_detections(self, labels: np.ndarray, stats: np.ndarray, score: np.ndarray, thr: float,
                       residual: np.ndarray | None, h: int, w: int) -> Detections:
        if not len(stats):
            return Detections.empty((h, w))
        boxes, scores, masks, flows = [], [], [], []
        for i, (x, y, bw, bh, _) in enumerate(stats, start=1):
            box = (slice(y, y + bh), slice(x, x + bw))  # a component lies within its box
            inside = labels[box] == i
            m = np.zeros((h, w), bool)
            m[box] = inside
            boxes.append([x, y, x + bw - 1, y + bh - 1])
            scores.append(float(np.clip(np.mean(score[box][inside]) / (2.0 * thr), 0.0, 1.0)))
            masks.append(m)
            flows.append(residual[box][inside].mean(axis=0) if residual is not None else (0.0, 0.0))
        return Detections(np.array(boxes, np.float32), np.array(scores, np.float32), np.stack(masks),
                          np.array(flows, np.float32))

    def _split(self, dets: Detections, residual: np.ndarray) -> Detections:
        """Split detections whose residual flow holds two clearly different motions."""
        import cv2

        s = self.settings
        out_boxes, out_scores, out_masks, out_flows = [], [], [], []
        all_parts: list[list[np.ndarray]] = []
        h, w = residual.shape[:2]
        changed = False
        for i in range(len(dets)):
            m = dets.masks[i]
            bx0, by0, bx1, by1 = (int(v) for v in dets.xyxy[i])  # the mask lies within its box
            ys, xs = np.nonzero(m[by0:by1 + 1, bx0:bx1 + 1])
            ys, xs = ys + by0, xs + bx0
            parts = [m]
            if len(xs) >= 200:
                step = max(1, len(xs) // 300)
                sel = slice(None, None, step)
                fl = residual[ys[sel], xs[sel]]
                if float(fl.std(axis=0).max()) < 0.25 * s.split_min_separation_px * self._px:
                    parts = [m]  # one coherent motion: nothing to split (and no k-means to pay for)
                    fl = None
            else:
                fl = None
            if fl is not None:
                feats = np.column_stack([fl, xs[sel] / (0.1 * w), ys[sel] / (0.1 * w)]).astype(np.float32)
                crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 10, 0.1)
                _, lab, centers = cv2.kmeans(feats, 2, None, crit, 1, cv2.KMEANS_PP_CENTERS)
                sep = float(np.linalg.norm(centers[0, :2] - centers[1, :2]))
                lab = lab.ravel()
                small = min(np.count_nonzero(lab == 0), np.count_nonzero(lab == 1))
                if sep >= s.split_min_separation_px * self._px and small >= 0.2 * len(lab):
                    full = residual[ys, xs]
                    d0 = np.linalg.norm(full - centers[0, :2], axis=1)
                    d1 = np.linalg.norm(full - centers[1, :2], axis=1)
                    assign = d1 < d0
                    parts = []
                    for k in (False, True):
                        pm = np.zeros((h, w), bool)
                        pm[ys[assign == k], xs[assign == k]] = True
                        pm = _largest_component(pm)
                        if pm.sum() >= s.min_area_frac * h * w:
                            parts.append(pm)
                    changed = changed or len(parts) == 2
                    if not parts:
                        parts = [m]
            all_parts.append(parts)
        if not changed:
            return dets
        for i, parts in enumerate(all_parts):
            for pm in parts:
                py, px = np.nonzero(pm)
                out_boxes.append([px.min(), py.min(), px.max(), py.max()])
                out_scores.append(float(dets.scores[i]))
                out_masks.append(pm)
                out_flows.append(residual[pm].mean(axis=0))
        return Detections(np.array(out_boxes, np.float32), np.array(out_scores, np.float32), np.stack(out_masks),
                          np.array(out_flows, np.float32))

    def _looming_only(self, translational, ego, inp, h, w) -> Detections:  # type: ignore[no-untyped-def]
        looming = self._looming(translational, ego, inp, h, w, exclude=None)
        return looming if looming is not None else Detections.empty((h, w))

    def _looming(self, translational: np.ndarray | None, ego: EgoMotion | None, inp: DetectorInput, h: int, w: int,
                 exclude: np.ndarray | None) -> Detections | None:
        """Regions in the central field whose time to contact is short (needs the FOE)."""
        import cv2

        s = self.settings
        if not s.looming or translational is None or ego is None or ego.foe is None:
            return None
        rx, ry, rn = self._offsets(ego.foe, h, w)
        radial = (translational[..., 0] * rx + translational[..., 1] * ry) / rn
        min_radial = s.looming_min_flow_px * self._px
        if s.looming_noise_k > 0:
            # The flow's noise, measured across the FOE lines, where static structure has none
            # (a mover is a minority the robust spread ignores); the radial part has the same.
            across = (translational[..., 1] * rx - translational[..., 0] * ry) / rn
            min_radial = max(min_radial, s.looming_noise_k * robust_sigma(across))
        self.debug["looming_min_radial_px"] = min_radial
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.where(radial > min_radial, rn / radial, np.inf).astype(np.float32)
        self.debug["ttc_frames"] = tau
        cw, ch = s.looming_central_frac * w / 2.0, s.looming_central_frac * h / 2.0
        central = (np.abs(np.arange(w) - (w - 1) / 2.0)[None, :] <= cw) & (np.abs(np.arange(h) - (h - 1) / 2.0)[:, None] <= ch)
        dt = inp.next_frame.timestamp_s - inp.frame.timestamp_s
        if not (0 < dt < 1.0):
            dt = 1.0 / 30.0  # timestamps that do not advance: assume a video rate
        limit_frames = s.looming_ttc_s / dt
        near = (tau < limit_frames) & central
        if exclude is not None:
            near &= ~exclude
        textured = None
        if s.looming_min_texture > 0 and near.any():
            window = max(3, int(round(s.photometric_window_frac * w)) | 1)
            textured = texture_strength(inp.frame.gray, window) >= s.looming_min_texture
            if s.looming_texture_gate == "pixel":
                near &= textured
                textured = None
        k = max(1, int(round(s.morph_frac * w)))
        m = cv2.morphologyEx(near.astype(np.uint8), cv2.MORPH_OPEN, np.ones((k, k), np.uint8))
        labels, stats = self._components(m > 0, h, w)
        if not len(stats):
            return None
        return self._looming_regions(labels, stats, tau, textured, translational, limit_frames, dt)

    def _looming_regions(self, labels: np.ndarray, stats: np.ndarray, tau: np.ndarray, textured: np.ndarray | None,
                         translational: np.ndarray, limit_frames: float, dt: float) -> Detections | None:
        """One looming detection per component, timed by its median ``tau`` (frames); with
        ``textured`` (the region gate) only components textured enough, timed on those pixels."""
        s = self.settings
        boxes, scores, masks, flows, frames = [], [], [], [], []
        for i, (x, y, bw, bh, _) in enumerate(stats, start=1):
            mm = labels == i
            timed = mm if textured is None else mm & textured
            if textured is not None and (not timed.any() or timed.sum() < s.looming_min_textured_frac * mm.sum()):
                continue
            t = float(np.median(tau[timed]))
            boxes.append([x, y, x + bw - 1, y + bh - 1])
            scores.append(float(np.clip(1.0 - t / limit_frames, 0.05, 1.0)))
            masks.append(mm)
            flows.append(translational[mm].mean(axis=0))
            frames.append(t)
        if not boxes:
            return None
        self.debug["looming_ttc_frames"] = frames
        self.debug["looming_ttc_s"] = [t * dt for t in frames]
        return Detections(np.array(boxes, np.float32), np.array(scores, np.float32), np.stack(masks),
                          np.array(flows, np.float32), kinds=("looming",) * len(boxes),
                          ttc_s=np.array(self.debug["looming_ttc_s"], np.float32))


def expansion_ttc_frames(flow: np.ndarray, mask: np.ndarray, *, max_samples: int = 400,
                         box: np.ndarray | None = None) -> float:
    """Time to contact, in frames, from the expansion of ``flow`` over ``mask``.

    An approaching surface's image grows about its own centre: fitting ``flow ~ A x + b`` over the
    region, the divergence ``trace(A)`` is ``2 / tau`` for a fronto-parallel surface.  ``inf``
    when the region does not expand (or is too small to fit).  ``tau`` counts frames from the
    *later* frame of the pair (the flow ``(x - c) / tau`` of a surface ``tau`` frames away then).

    Method: Cipolla & Blake, "Surface orientation and time to contact from image divergence and
    deformation", ECCV 1992 (divergence of an affine flow = 2 / tau for a frontal surface).

    Examples
    --------
    A pure zoom about ``(40, 30)`` that reaches the camera in 20 frames:

    >>> import numpy as np
    >>> ys, xs = np.mgrid[0:60, 0:80].astype(np.float32)
    >>> flow = np.dstack([(xs - 40) / 20, (ys - 30) / 20]).astype(np.float32)
    >>> round(expansion_ttc_frames(flow, np.ones((60, 80), bool)), 3)
    20.0
    >>> expansion_ttc_frames(-flow, np.ones((60, 80), bool))  # contracting: receding
    inf
    """
    if box is not None:  # the mask lies within this inclusive xyxy box: search only there
        x0, y0 = max(0, int(box[0])), max(0, int(box[1]))
        ys, xs = np.nonzero(mask[y0:int(box[3]) + 1, x0:int(box[2]) + 1])
        ys, xs = ys + y0, xs + x0
    else:
        ys, xs = np.nonzero(mask)
    n = len(xs)
    if n < 12:
        return float("inf")
    if n > max_samples:
        sel = np.linspace(0, n - 1, max_samples).astype(np.intp)
        xs, ys = xs[sel], ys[sel]
    if np.ptp(xs) < 3 or np.ptp(ys) < 3:
        return float("inf")
    X = np.column_stack([xs - xs.mean(), ys - ys.mean(), np.ones(len(xs))]).astype(np.float64)
    f = flow[ys, xs].astype(np.float64)
    try:  # least squares by the (3 x 3) normal equations: far cheaper than an SVD per detection
        coef = np.linalg.solve(X.T @ X, X.T @ f)
    except np.linalg.LinAlgError:
        return float("inf")
    div = float(coef[0, 0] + coef[1, 1])
    return 2.0 / div if div > 1e-4 else float("inf")


def _with_expansion_ttc(dets: Detections, flow: np.ndarray, inp: DetectorInput) -> Detections:
    """``dets`` with ``ttc_s`` from each mask's flow expansion (looming ones keep theirs)."""
    from dataclasses import replace

    dt = inp.next_frame.timestamp_s - inp.frame.timestamp_s
    if not (0 < dt < 1.0):
        dt = 1.0 / 30.0
    ttc = np.full(len(dets), np.inf, np.float32) if dets.ttc_s is None else dets.ttc_s.copy()
    if dets.masks is not None:
        for i, kind in enumerate(dets.kinds):
            if kind == "moving":
                ttc[i] = expansion_ttc_frames(flow, dets.masks[i], box=dets.xyxy[i]) * dt
    return replace(dets, ttc_s=ttc)


def _scaled_input(inp: DetectorInput, w: int, h: int) -> DetectorInput:
    """The same frame pair at ``w x h``: images, flow (vectors scaled), camera and ego-motion."""
    import cv2
    from dataclasses import replace

    from flowavoid.types import FlowField, Frame

    assert inp.flow is not None
    H0, W0 = inp.flow.shape
    sx, sy = w / W0, h / H0
    # INTER_AREA is fast only for integer factors; elsewhere linear is ~4x cheaper.
    integer = abs(W0 / w - round(W0 / w)) < 1e-6 and abs(H0 / h - round(H0 / h)) < 1e-6
    interp = cv2.INTER_AREA if integer else cv2.INTER_LINEAR
    flow = cv2.resize(inp.flow.flow, (w, h), interpolation=interp)
    flow[..., 0] *= sx
    flow[..., 1] *= sy
    conf = None if inp.flow.confidence is None else cv2.resize(inp.flow.confidence, (w, h), interpolation=interp)

    def frame(f: Frame) -> Frame:
        return Frame(cv2.resize(f.image, (w, h), interpolation=interp), f.timestamp_s, f.index)

    ego = inp.ego
    if ego is not None:
        S = np.diag([sx, sy, 1.0])
        ego = replace(ego, matrix=None if ego.matrix is None else S @ ego.matrix @ np.linalg.inv(S),
                      foe=None if ego.foe is None else ((ego.foe[0] + 0.5) * sx - 0.5, (ego.foe[1] + 0.5) * sy - 0.5))
    # The next frame is only compared in gray: resize that and expand (a third of the work).
    g1 = cv2.resize(inp.next_frame.gray, (w, h), interpolation=interp)
    nxt = Frame(cv2.cvtColor(g1, cv2.COLOR_GRAY2BGR), inp.next_frame.timestamp_s, inp.next_frame.index)
    nxt.__dict__["gray"] = g1  # cached_property: the gray the detector reads
    return DetectorInput(frame(inp.frame), nxt, inp.camera.scaled(w, h),
                         FlowField(flow, conf, inp.flow.backend), inp.sparse, ego, inp.backward_flow)


def _upscaled(dets: Detections, shape: tuple[int, int], fx: float, fy: float) -> Detections:
    """Detections found at a reduced size, back at ``shape`` (H, W)."""
    import cv2

    if not len(dets):
        return Detections.empty(shape)
    h, w = shape
    boxes = dets.xyxy.copy()
    # Inclusive pixel corners: pixel i at the small size covers [i*f, (i+1)*f - 1] at full size.
    boxes[:, 0] = boxes[:, 0] * fx
    boxes[:, 1] = boxes[:, 1] * fy
    boxes[:, 2] = np.minimum((boxes[:, 2] + 1) * fx - 1, w - 1)
    boxes[:, 3] = np.minimum((boxes[:, 3] + 1) * fy - 1, h - 1)
    masks = None
    if dets.masks is not None:
        # Bilinear, then halfway: smooth boundaries instead of nearest-neighbour blocks.
        masks = np.stack([cv2.resize(m.astype(np.uint8) * 255, (w, h), interpolation=cv2.INTER_LINEAR) > 127
                          for m in dets.masks])
    flows = None if dets.flow is None else dets.flow * np.array([fx, fy], np.float32)
    return Detections(boxes.astype(np.float32), dets.scores, masks, flows, dets.kinds, dets.ttc_s)


class _PixelGrid:
    """Per-detector memo of the pixel coordinate grids for the last size (the hot path reuses them)."""

    def __init__(self) -> None:
        self._shape: tuple[int, int] | None = None
        self._grids: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        if self._grids is None or self._shape != (h, w):
            gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
            self._shape, self._grids = (h, w), (gx, gy)
        return self._grids


def _carry(prob: np.ndarray, flow: np.ndarray, grid: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Move ``prob`` (frame t-1) along ``flow`` (t-1 -> t) into frame t (backward sampling approximation).

    ``grid`` is the ``(gx, gy)`` pixel coordinate pair of ``prob``'s size.
    """
    import cv2

    gx, gy = grid
    return cv2.remap(prob, gx - flow[..., 0], gy - flow[..., 1], cv2.INTER_LINEAR, borderValue=0)


def _illumination_change(img: np.ndarray, bg: np.ndarray, g: np.ndarray, gb: np.ndarray, min_ratio: float,
                         max_ratio: float, chroma_tolerance: float, window: int) -> np.ndarray:
    """Pixels where the frame is the background under other light: a cast or passing shadow.

    Light changes scale every channel by a common factor (chromaticity kept) and keep the
    texture (high local normalised cross-correlation with the background); an object replaces
    both.  Where neither image has texture, the colour test alone decides.
    """
    import cv2

    r0, r1, r2 = cv2.split((img + 1.0) / (bg + 1.0))
    rmin = cv2.min(cv2.min(r0, r1), r2)
    rmax = cv2.max(cv2.max(r0, r1), r2)
    darker = (rmin >= min_ratio) & (rmax <= max_ratio)
    lighter = (rmin >= 1.0 / max_ratio) & (rmax <= 1.0 / min_ratio)
    same_color = (rmax - rmin) <= chroma_tolerance * cv2.max(rmax, 1.0)
    k = (window, window)
    mg, mb = cv2.boxFilter(g, -1, k), cv2.boxFilter(gb, -1, k)
    vg = cv2.boxFilter(g * g, -1, k) - mg * mg
    vb = cv2.boxFilter(gb * gb, -1, k) - mb * mb
    cov = cv2.boxFilter(g * gb, -1, k) - mg * mb
    textured = (vg > 16.0) & (vb > 16.0)
    ncc = cov / np.sqrt(np.maximum(vg * vb, 1e-6))
    texture_kept = np.where(textured, ncc > 0.7, True)
    return (darker | lighter) & same_color & texture_kept


def _max_corner_motion(ego: EgoMotion, w: int, h: int, pts: np.ndarray | None = None) -> float:
    """How far the ego-motion moves the image, in pixels: the median over a coarse grid.

    (The median, not the corners: a homography fitted to a static scene extrapolates its
    noise to the corners.)  ``inf`` for a translating camera with an FOE.  ``pts`` is
    :func:`_motion_grid` ``(w, h)``, when the caller keeps it.
    """
    if ego.matrix is None:
        return 0.0
    if ego.model == "essential" and ego.foe is not None:
        return float("inf")
    if pts is None:
        pts = _motion_grid(w, h)
    moved = ego.matrix @ pts
    moved = moved[:2] / moved[2]
    return float(np.median(np.hypot(*(moved - pts[:2]))))


def _motion_grid(w: int, h: int) -> np.ndarray:
    """``(3, 48)`` homogeneous points on an 8 x 6 grid spanning a ``w x h`` image."""
    xs, ys = np.meshgrid(np.linspace(0, w - 1, 8), np.linspace(0, h - 1, 6))
    return np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])


def _fill_binary_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` (uint8 0/1) with every hole inside its components filled."""
    import cv2

    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = np.zeros_like(mask)
    cv2.drawContours(out, contours, -1, 1, -1)
    return out


def _fill_holes(labels: np.ndarray, stats: np.ndarray | None = None) -> np.ndarray:
    """Fill the holes of every labelled component (outer contours filled with their label).

    With ``stats`` (row ``k - 1`` holds label ``k``'s ``x, y, w, h``) each component is filled
    within its own box grown by a pixel: the same result for a fraction of the work.
    """
    import cv2

    out = labels.copy()
    hh, ww = labels.shape
    for i in range(1, int(labels.max()) + 1):
        y0, y1, x0, x1 = 0, hh, 0, ww
        if stats is not None and i - 1 < len(stats):
            x, y, bw, bh = (int(v) for v in stats[i - 1][:4])
            y0, y1, x0, x1 = max(0, y - 1), min(hh, y + bh + 1), max(0, x - 1), min(ww, x + bw + 1)
        m = (labels[y0:y1, x0:x1] == i).astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        filled = np.zeros_like(m)
        cv2.drawContours(filled, contours, -1, 1, -1)
        view = out[y0:y1, x0:x1]
        view[(filled > 0) & (view == 0)] = i
    return out


def _largest_component(mask: np.ndarray) -> np.ndarray:
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask
    return labels == (1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])))


def _concat(a: Detections, b: Detections | None, shape: tuple[int, int]) -> Detections:
    if b is None or not len(b):
        return a
    if not len(a):
        return b
    ttc = None
    if a.ttc_s is not None or b.ttc_s is not None:
        ttc = np.concatenate([a.ttc_s if a.ttc_s is not None else np.full(len(a), np.inf, np.float32),
                              b.ttc_s if b.ttc_s is not None else np.full(len(b), np.inf, np.float32)])
    return Detections(np.concatenate([a.xyxy, b.xyxy]), np.concatenate([a.scores, b.scores]),
                      np.concatenate([a.masks, b.masks]) if a.masks is not None and b.masks is not None else None,
                      np.concatenate([a.flow, b.flow]) if a.flow is not None and b.flow is not None else None,
                      a.kinds + b.kinds, ttc)
