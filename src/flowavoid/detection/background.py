"""Static-camera detectors: OpenCV's MOG2 and KNN background subtractors, and a SuBSENSE-style
sample-consensus model with per-pixel adaptive thresholds (``subsense``, at the end).

These detectors look at the images alone (``needs = "image"``: the pipeline then skips the flow
stage).  They learn a per-pixel model of the background over the last ``history`` frames and
report the pixels that do not fit it, so they only make sense for a camera that does not move
(CDnet's "baseline" category, a drone hovering still).  MOG2 and KNN are kept as the
references that motion-based detectors are compared with on CDnet; ``subsense`` is the
detector of the ``hover`` preset (a drone holding still), not for a moving camera.

Per frame: ``apply`` the subtractor to the *earlier* frame of the pair (results are in its
coordinates, as for every detector), keep the definite foreground (255; shadows, which the
subtractors mark 127, count as background), a small opening removes speckle and a small closing
joins the fragments of one object (parts that happen to match the background), and connected
components larger than ``min_area_frac`` of the frame become detections (box, mask, score =
the fraction of the box the component fills).  While the model is still learning (the first
``warmup_frames`` frames since construction or :meth:`reset`) nothing is reported: the first
frames are all foreground to a subtractor that has seen nothing yet.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from flowavoid.detection.base import DETECTORS, Detector, DetectorInput
from flowavoid.errors import ShapeError
from flowavoid.settings import Settings
from flowavoid.types import Detections

__all__ = ["BackgroundSubtractorDetector", "MOG2Detector", "KNNDetector", "AdaptiveConsensusDetector",
           "foreground_to_detections", "lbsp", "hamming16", "FOREGROUND_VALUE", "SHADOW_VALUE"]

#: What OpenCV's subtractors write for foreground and for shadow pixels.
FOREGROUND_VALUE = 255
SHADOW_VALUE = 127


class _BackgroundSettings(Settings):
    history: int = Field(500, ge=1, le=100_000, description="frames the background model remembers")
    detect_shadows: bool = Field(True, description="mark shadows (then treated as background) instead of foreground")
    learning_rate: float = Field(-1.0, ge=-1.0, le=1.0,
                                 description="model update rate per frame; -1 = automatic (1 / frames seen, up to history)")
    open_kernel_px: int = Field(3, ge=0, le=31, description="side of the square opening that removes speckle; 0 = none")
    close_kernel_px: int = Field(5, ge=0, le=31,
                                 description="side of the square closing (after the opening) that joins the fragments of one object; 0 = none")
    min_area_frac: float = Field(0.0005, ge=0, le=1, description="smallest detection, fraction of the frame area")
    connectivity: Literal[4, 8] = Field(8, description="connected-component connectivity")
    warmup_frames: int = Field(10, ge=0, description="frames learnt before anything is reported")


def foreground_to_detections(foreground: np.ndarray, *, min_area_px: float, connectivity: int = 8,
                             flow: np.ndarray | None = None) -> Detections:
    """Connected components of a foreground mask as detections.

    Parameters
    ----------
    foreground:
        ``(H, W)`` bool, True = foreground.
    min_area_px:
        Components with fewer pixels are dropped.
    connectivity:
        4 or 8.
    flow:
        Optional ``(H, W, 2)`` float32 flow; each detection's ``flow`` is its mean over the
        component (zeros when None).

    Returns
    -------
    Detections with inclusive ``xyxy`` boxes, one ``(H, W)`` mask each, and score = the fraction
    of its box the component fills, in ``(0, 1]``.
    """
    import cv2

    if not isinstance(foreground, np.ndarray) or foreground.ndim != 2:
        raise ShapeError(f"foreground: expected an (H, W) mask, got {getattr(foreground, 'shape', type(foreground).__name__)}")
    h, w = foreground.shape
    n, labels, stats, _ = cv2.connectedComponentsWithStats(foreground.astype(np.uint8), connectivity=connectivity,
                                                           ltype=cv2.CV_32S)
    keep = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= max(1.0, min_area_px)]
    if not keep:
        return Detections.empty((h, w))
    x, y = stats[keep, cv2.CC_STAT_LEFT], stats[keep, cv2.CC_STAT_TOP]
    bw, bh = stats[keep, cv2.CC_STAT_WIDTH], stats[keep, cv2.CC_STAT_HEIGHT]
    boxes = np.stack([x, y, x + bw - 1, y + bh - 1], axis=1).astype(np.float32)
    scores = (stats[keep, cv2.CC_STAT_AREA] / (bw * bh).astype(np.float64)).astype(np.float32)
    masks = np.stack([labels == i for i in keep])
    mean_flow = np.zeros((len(keep), 2), np.float32)
    if flow is not None:
        mean_flow = np.array([flow[m].mean(axis=0) for m in masks], np.float32)
    return Detections(boxes, scores, masks, mean_flow)


class BackgroundSubtractorDetector(Detector):
    """Shared logic of the OpenCV background subtractors (stateful: :meth:`reset` starts over)."""

    needs: ClassVar[str] = "image"
    Settings: ClassVar[type[Settings]] = _BackgroundSettings

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        import cv2

        k_open, k_close = self.settings.open_kernel_px, self.settings.close_kernel_px
        self._open_kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k_open, k_open)) if k_open > 0 else None
        self._close_kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k_close, k_close)) if k_close > 0 else None
        self._subtractor: Any = None
        self._shape: tuple[int, int] | None = None
        self.frames_seen = 0
        self.debug: dict[str, Any] = {}
        self.reset()

    @abstractmethod
    def _create(self) -> Any:
        """A fresh OpenCV ``BackgroundSubtractor``."""

    def reset(self) -> None:
        """Forget the background model (a new subtractor is created)."""
        self._subtractor = self._create()
        self._shape = None
        self.frames_seen = 0
        self.debug = {}

    def foreground(self, image: np.ndarray) -> np.ndarray:
        """Learn from ``image`` ((H, W, 3) uint8 BGR) and return its ``(H, W)`` bool foreground.

        Definite foreground only (shadows are background), after the opening and the closing.
        """
        import cv2

        shape = image.shape[:2]
        if self._shape is None:
            self._shape = shape
        elif shape != self._shape:
            raise ShapeError(f"{self.registry_name}: frame is {shape[1]}x{shape[0]} but the background model was "
                             f"learnt at {self._shape[1]}x{self._shape[0]}; call reset() before changing size")
        raw = self._subtractor.apply(image, learningRate=self.settings.learning_rate)
        self.frames_seen += 1
        fg = np.where(raw == FOREGROUND_VALUE, np.uint8(255), np.uint8(0))
        if self._open_kernel is not None:
            fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, self._open_kernel)
        if self._close_kernel is not None:
            fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, self._close_kernel)
        return fg > 0

    def update(self, inp: DetectorInput) -> Detections:
        """Detections in ``inp.frame`` (the earlier frame of the pair, which is what is learnt from)."""
        s = self.settings
        fg = self.foreground(inp.frame.image)
        h, w = fg.shape
        self.debug = {"foreground_frac": float(np.count_nonzero(fg)) / float(h * w),
                      "warming_up": self.frames_seen <= s.warmup_frames}
        if self.frames_seen <= s.warmup_frames:
            return Detections.empty((h, w))
        flow = inp.flow.flow if inp.flow is not None else None
        return foreground_to_detections(fg, min_area_px=s.min_area_frac * h * w, connectivity=s.connectivity,
                                        flow=flow)


@DETECTORS.register("mog2")
class MOG2Detector(BackgroundSubtractorDetector):
    """OpenCV's Gaussian-mixture background subtractor (Zivkovic 2004/2006); static camera only."""

    summary = "OpenCV MOG2 background subtraction (static-camera reference; no flow)"

    class Settings(_BackgroundSettings):
        var_threshold: float = Field(16.0, gt=0, description="squared Mahalanobis distance above which a pixel is foreground")

    def _create(self) -> Any:
        import cv2

        s = self.settings
        return cv2.createBackgroundSubtractorMOG2(history=s.history, varThreshold=s.var_threshold,
                                                  detectShadows=s.detect_shadows)


@DETECTORS.register("knn")
class KNNDetector(BackgroundSubtractorDetector):
    """OpenCV's k-nearest-neighbours background subtractor (Zivkovic 2006); static camera only."""

    summary = "OpenCV KNN background subtraction (static-camera reference; no flow)"

    class Settings(_BackgroundSettings):
        dist2_threshold: float = Field(400.0, gt=0, description="squared distance to the samples above which a pixel is foreground")

    def _create(self) -> Any:
        import cv2

        s = self.settings
        return cv2.createBackgroundSubtractorKNN(history=s.history, dist2Threshold=s.dist2_threshold,
                                                 detectShadows=s.detect_shadows)


# --------------------------------------------------------------------------------------------
# SuBSENSE-style sample consensus with adaptive per-pixel thresholds and feedback
# --------------------------------------------------------------------------------------------

#: The 16 LBSP neighbours in a 5 x 5 window (St-Charles & Bilodeau 2014, figure 1).
LBSP_OFFSETS = ((-2, -2), (0, -2), (2, -2), (-1, -1), (0, -1), (1, -1), (-2, 0), (-1, 0),
                (1, 0), (2, 0), (-1, 1), (0, 1), (1, 1), (-2, 2), (0, 2), (2, 2))


def lbsp(gray: np.ndarray, reference: np.ndarray, relative_threshold: float) -> np.ndarray:
    """Local binary similarity patterns, ``(H, W)`` uint16.

    Bit ``k`` is set where neighbour ``k`` of ``gray`` differs from ``reference`` (the centre
    intensity: the same image for intra-LBSP, a background sample for inter-LBSP) by at most
    ``relative_threshold * reference``.  Texture, not colour: a uniform region gives all bits set.
    """
    import cv2

    g = gray.astype(np.float32)
    ref = reference.astype(np.float32)
    tol = relative_threshold * ref + 1.0
    padded = cv2.copyMakeBorder(g, 2, 2, 2, 2, cv2.BORDER_REPLICATE)
    h, w = g.shape
    out = np.zeros((h, w), np.uint16)
    for k, (dx, dy) in enumerate(LBSP_OFFSETS):
        neighbour = padded[2 + dy:2 + dy + h, 2 + dx:2 + dx + w]
        out |= (np.abs(neighbour - ref) <= tol).astype(np.uint16) << np.uint16(k)
    return out


def hamming16(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Bits that differ between two uint16 arrays (uint8, 0..16); broadcasts like ``a ^ b``."""
    return np.bitwise_count(np.bitwise_xor(a, b)).astype(np.uint8, copy=False)


def _masked_copy(planes: np.ndarray, desc: np.ndarray, where: np.ndarray, colors: np.ndarray,
                 descriptors: np.ndarray) -> None:
    """``colors[c][where] = planes[c][where]`` and ``descriptors[where] = desc[where]``, in place
    (OpenCV's masked copy: far faster than numpy's boolean scatter)."""
    import cv2

    mask = where.view(np.uint8)
    for c in range(planes.shape[0]):
        cv2.copyTo(planes[c], mask, colors[c])
    cv2.copyTo(desc, mask, descriptors)


def _count_and_closest(color: np.ndarray, texture: np.ndarray, color_thr: np.ndarray,
                       texture_thr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Over the first axis (samples): how many match in colour and texture (uint8), and the
    smallest combined distance ``64 colour + 765 texture`` (uint16; 24480 = 1.0 normalised)."""
    ok = color <= color_thr[None]
    ok &= texture <= texture_thr[None]
    combined = np.multiply(texture, np.uint16(765), dtype=np.uint16)
    combined += color << np.uint16(6)  # 64 colour
    return ok.sum(axis=0, dtype=np.uint8), combined.min(axis=0)


@DETECTORS.register("subsense", aliases=("adaptive",))
class AdaptiveConsensusDetector(Detector):
    """Sample-consensus background model with per-pixel adaptive thresholds and feedback.

    After SuBSENSE (St-Charles, Bilodeau & Bergevin, IEEE TIP 2015): each pixel keeps ``samples``
    past observations (colour + an LBSP texture descriptor); it is background when at least
    ``min_matches`` samples lie within its distance threshold in colour (L1) *and* texture
    (Hamming).  Feedback per pixel: ``d_min``, a moving average of the smallest normalised
    distance (how dynamic the background is there), and ``v``, which grows where the
    segmentation blinks; the threshold factor ``R`` rises towards ``(1 + 2 d_min)^2`` by
    ``v * r_step`` and falls by ``r_step / v`` otherwise, and the update interval ``T`` (a
    background pixel replaces one random sample with probability ``1 / T``, and spreads to a
    neighbour) rises under foreground and falls in background, by ``1 / (v d_min)`` and
    ``v / d_min``.  The defaults are the paper's (fewer samples); none was tuned on CDnet, and
    on hovering simulator scenes (tuning seeds, tello sensors) neither fewer samples nor half
    resolution kept the J of these.  Distances are integers over all samples at once (OpenCV
    ``absdiff``, numpy popcount), sample updates masked copies: about 11 ms per 320 x 240 frame
    on one core, against 60 ms for the per-pixel float version it replaced.
    Static camera only; ``needs = "image"``.
    """

    summary = "SuBSENSE-style colour + LBSP sample consensus, per-pixel adaptive thresholds and feedback (static camera)"
    needs: ClassVar[str] = "image"

    class Settings(_BackgroundSettings):
        samples: int = Field(20, ge=2, le=64, description="background samples kept per pixel")
        min_matches: int = Field(2, ge=1, description="samples that must match for background")
        color_threshold: float = Field(30.0, gt=0, description="base colour distance (L1 over BGR, gray levels)")
        lbsp_threshold: int = Field(3, ge=0, le=16, description="base texture distance (LBSP Hamming bits)")
        lbsp_relative: float = Field(0.3, gt=0, le=1, description="LBSP similarity: neighbour within this fraction of the centre")
        r_step: float = Field(0.01, gt=0, description="threshold-factor step of the feedback")
        t_lower: float = Field(2.0, ge=1, description="fastest update interval (frames)")
        t_upper: float = Field(256.0, ge=1, description="slowest update interval (frames)")
        work_scale: float = Field(1.0, gt=0.1, le=1.0, description="keep the model at this fraction of the processing resolution (fewer pixels to compare; the foreground is scaled back up before the median filter)")
        median_px: int = Field(9, ge=0, le=31, description="median filter of the raw segmentation (odd; 0 = none)")
        seed: int = Field(0, ge=0, description="seed of the random sample updates")
        open_kernel_px: int = Field(3, ge=0, le=31, description="side of the square opening that removes speckle; 0 = none")
        close_kernel_px: int = Field(5, ge=0, le=31, description="side of the square closing that joins fragments; 0 = none")
        warmup_frames: int = Field(20, ge=0, description="frames learnt before anything is reported")

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self.debug: dict[str, Any] = {}
        self.reset()

    def reset(self) -> None:
        self._colors: np.ndarray | None = None   # (N, 3, H, W) uint8: colour planes of every sample
        self._lbsp: np.ndarray | None = None     # (N, H, W) uint16
        self._r: np.ndarray | None = None
        self._t: np.ndarray | None = None
        self._v: np.ndarray | None = None
        self._d_min: np.ndarray | None = None
        self._last_fg: np.ndarray | None = None
        self._tiled: np.ndarray | None = None   # scratch: the frame's planes once per sample
        self._rng = np.random.default_rng(self.settings.seed)
        self.frames_seen = 0
        self.debug = {}

    def _init_model(self, planes: np.ndarray, desc: np.ndarray) -> None:
        """Every sample from the first frame, jittered by a pixel (the spatial prior of ViBe)."""
        s = self.settings
        h, w = desc.shape
        pad_c = np.pad(planes, ((0, 0), (1, 1), (1, 1)), mode="edge")
        pad_d = np.pad(desc, 1, mode="edge")
        self._colors = np.empty((s.samples, 3, h, w), np.uint8)
        self._lbsp = np.empty((s.samples, h, w), np.uint16)
        for n in range(s.samples):
            dx, dy = (int(v) for v in self._rng.integers(0, 3, 2)) if n else (1, 1)
            self._colors[n] = pad_c[:, dy:dy + h, dx:dx + w]
            self._lbsp[n] = pad_d[dy:dy + h, dx:dx + w]
        self._r = np.ones((h, w), np.float32)
        self._t = np.full((h, w), s.t_lower, np.float32)
        self._v = np.ones((h, w), np.float32)
        self._d_min = np.zeros((h, w), np.float32)
        self._last_fg = np.zeros((h, w), bool)

    def _distances(self, planes: np.ndarray, desc: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Colour (L1 over BGR, uint16 gray levels) and texture (Hamming bits, uint8) distances to
        the first ``count`` samples, ``(count, H, W)`` each; integer arithmetic throughout."""
        import cv2

        assert self._colors is not None and self._lbsp is not None
        _, _, h, w = self._colors.shape
        if self._tiled is None or self._tiled.shape[0] != count or self._tiled.shape[2:] != (h, w):
            self._tiled = np.empty((count, 3, h, w), np.uint8)
        self._tiled[:] = planes[None]
        diff = cv2.absdiff(self._colors[:count].reshape(count * 3 * h, w),
                           self._tiled.reshape(count * 3 * h, w)).reshape(count, 3, h, w)
        color = np.add(diff[:, 0], diff[:, 1], dtype=np.uint16)
        color += diff[:, 2]
        return color, hamming16(self._lbsp[:count], desc[None])

    def _consensus(self, planes: np.ndarray, desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(matching samples (H, W) uint8, smallest normalised distance (H, W) float32)``."""
        s = self.settings
        assert self._colors is not None and self._r is not None
        # Integer distances against integer thresholds: d <= thr is d <= floor(thr).
        color_thr = np.minimum(np.floor(self._r * np.float32(s.color_threshold)), 65535).astype(np.uint16)
        texture_thr = np.minimum(np.floor(np.exp2(np.rint(self._r)) + s.lbsp_threshold), 255).astype(np.uint8)
        color, texture = self._distances(planes, desc, self._colors.shape[0])
        matches, closest = _count_and_closest(color, texture, color_thr, texture_thr)
        # Normalised distance 0.5 (colour / (3 * 255 / 4) + texture / 16) was scaled by 24480.
        return matches, np.minimum(1.0, closest / np.float32(24480.0)).astype(np.float32)

    def segment(self, image: np.ndarray) -> np.ndarray:
        """Learn from ``image`` ((H, W, 3) uint8 BGR) and return its raw ``(H, W)`` bool foreground."""
        import cv2

        s = self.settings
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        planes = np.ascontiguousarray(np.moveaxis(image, 2, 0))
        desc = lbsp(gray, gray, s.lbsp_relative)
        if self._colors is None:
            self._init_model(planes, desc)
        assert self._colors is not None and self._r is not None and self._d_min is not None
        if self._colors.shape[2:] != gray.shape:
            raise ShapeError(f"{self.registry_name}: frame is {gray.shape[1]}x{gray.shape[0]} but the background "
                             f"model was learnt at {self._colors.shape[3]}x{self._colors.shape[2]}; call reset() first")
        matches, d_now = self._consensus(planes, desc)
        fg = matches < s.min_matches
        self._feedback(fg, d_now)
        self._update_samples(~fg, planes, desc)
        self.frames_seen += 1
        return fg

    def _feedback(self, fg: np.ndarray, d_now: np.ndarray) -> None:
        """The per-pixel feedback: d_min, blinking v, threshold factor R, update interval T."""
        s = self.settings
        assert self._r is not None and self._t is not None and self._v is not None and self._d_min is not None
        alpha = np.float32(1.0 / min(self.frames_seen + 1, 100))
        self._d_min += alpha * (d_now - self._d_min)
        blink = fg ^ self._last_fg if self._last_fg is not None else np.zeros_like(fg)
        self._v = np.maximum(np.float32(1.0), self._v + np.where(blink, np.float32(1.0), np.float32(-0.1)))
        grow = self._r < (1.0 + 2.0 * self._d_min) ** 2
        step = np.float32(s.r_step)
        self._r = np.maximum(np.float32(1.0), np.where(grow, self._r + self._v * step, self._r - step / self._v))
        d = np.maximum(self._d_min, np.float32(1e-3))
        self._t = np.clip(np.where(fg, self._t + 1.0 / (self._v * d), self._t - self._v / d),
                          np.float32(s.t_lower), np.float32(s.t_upper))
        self._last_fg = fg

    def _update_samples(self, background: np.ndarray, planes: np.ndarray, desc: np.ndarray) -> None:
        """Each background pixel replaces a sample with probability 1/T, here and at a neighbour.

        The sample slot (and the neighbour's direction) is drawn once per frame for every pixel
        updated in it: each pixel still replaces a uniformly random slot at each of its updates
        (the slots of successive frames are independent), and the replacement is two masked
        copies instead of a scatter over random indices.
        """
        assert self._colors is not None and self._lbsp is not None and self._t is not None
        h, w = background.shape
        chosen = background & (self._rng.random((h, w), np.float32) * self._t < 1.0)
        if not chosen.any():
            return
        n_here, n_there = (int(v) for v in self._rng.integers(0, self._colors.shape[0], 2))
        _masked_copy(planes, desc, chosen, self._colors[n_here], self._lbsp[n_here])
        # Spatial diffusion (ViBe): the same observation also becomes a neighbour's sample.
        dy, dx = (int(v) for v in self._rng.integers(-1, 2, 2))
        src = (slice(max(0, -dy), h - max(0, dy)), slice(max(0, -dx), w - max(0, dx)))
        dst = (slice(max(0, dy), h - max(0, -dy)), slice(max(0, dx), w - max(0, -dx)))
        moved_planes, moved_desc = np.zeros_like(planes), np.zeros_like(desc)
        moved_chosen = np.zeros_like(chosen)
        moved_planes[:, dst[0], dst[1]] = planes[:, src[0], src[1]]
        moved_desc[dst] = desc[src]
        moved_chosen[dst] = chosen[src]
        _masked_copy(moved_planes, moved_desc, moved_chosen, self._colors[n_there], self._lbsp[n_there])

    def foreground(self, image: np.ndarray) -> np.ndarray:
        """Learn from ``image`` and return the post-processed ``(H, W)`` bool foreground."""
        import cv2

        s = self.settings
        h, w = image.shape[:2]
        if s.work_scale < 1.0:
            small = (max(8, round(w * s.work_scale)), max(8, round(h * s.work_scale)))
            fg = self.segment(cv2.resize(image, small, interpolation=cv2.INTER_AREA)).astype(np.uint8) * 255
            fg = np.where(cv2.resize(fg, (w, h), interpolation=cv2.INTER_LINEAR) >= 128, np.uint8(255), np.uint8(0))
        else:
            fg = self.segment(image).astype(np.uint8) * 255
        if s.median_px >= 3:
            fg = cv2.medianBlur(fg, s.median_px | 1)
        if s.open_kernel_px > 0:
            fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((s.open_kernel_px, s.open_kernel_px), np.uint8))
        if s.close_kernel_px > 0:
            fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, np.ones((s.close_kernel_px, s.close_kernel_px), np.uint8))
        return fg > 0

    def update(self, inp: DetectorInput) -> Detections:
        """Detections in ``inp.frame`` (the earlier frame of the pair, which is what is learnt from)."""
        s = self.settings
        fg = self.foreground(inp.frame.image)
        h, w = fg.shape
        warming = self.frames_seen <= s.warmup_frames
        self.debug = {"foreground_frac": float(np.count_nonzero(fg)) / float(h * w), "warming_up": warming,
                      "mean_threshold_factor": float(self._r.mean()) if self._r is not None else 1.0}
        if warming:
            return Detections.empty((h, w))
        flow = inp.flow.flow if inp.flow is not None else None
        return foreground_to_detections(fg, min_area_px=s.min_area_frac * h * w, connectivity=s.connectivity,
                                        flow=flow)
