"""Dense optical-flow backends: OpenCV's methods behind one interface.

Flight backends (fast enough for a small drone's CPU):

* ``farneback`` -- polynomial expansion (the study's dense method, with its parameters);
* ``dense_lk`` -- Lucas-Kanade on a grid, interpolated edge-aware (OpenCV's SparseToDense);
* ``rlof`` -- robust local optical flow on a grid, interpolated (OpenCV's DenseRLOF);
* ``dis`` and ``dis_ultrafast`` / ``dis_fast`` / ``dis_medium`` -- dense inverse search.

Reference-only backends (``reference_only = True``: seconds per frame, for offline ground
truth comparisons): ``tvl1``, ``deepflow``, ``pcaflow``.

Every backend takes frames or uint8 arrays, converts them at its edge to what the OpenCV method
needs (gray or BGR), and returns a :class:`~flowavoid.types.FlowField` (``(H, W, 2)`` float32,
x then y, pixels per frame).  The OpenCV object is made once per backend instance.  No backend
sets OpenCV's thread count: the caller decides.

Some OpenCV methods read or write out of bounds on small images (found with valgrind on
OpenCV 5.1); each class states the smallest size it accepts in ``min_size_px`` and rejects
smaller images with :class:`~flowavoid.errors.ShapeError` instead of letting OpenCV corrupt
memory.
"""

from __future__ import annotations

import logging
from abc import abstractmethod
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.flow.base import FLOW_BACKENDS, DenseFlowBackend, ImageLike, check_image, as_bgr, as_gray
from flowavoid.settings import Settings
from flowavoid.types import FlowField

__all__ = [
    "OpenCVDenseBackend",
    "FarnebackFlow",
    "DenseLKFlow",
    "RLOFFlow",
    "DISFlow",
    "DISUltrafastFlow",
    "DISFastFlow",
    "DISMediumFlow",
    "TVL1Flow",
    "DeepFlow",
    "PCAFlow",
]

logger = logging.getLogger(__name__)


class OpenCVDenseBackend(DenseFlowBackend):
    """Shared driver of the OpenCV dense backends.

    Subclasses say which input the method takes (``input_kind``), the smallest image they
    accept (``min_size_px``), build their OpenCV object once in :meth:`_make_engine`, and
    compute one pair in :meth:`_flow`.  In streaming mode the converted previous frame is
    kept, so each frame is converted once.
    """

    #: ``"gray"`` (``(H, W)`` uint8) or ``"bgr"`` (``(H, W, 3)`` uint8): what ``_flow`` receives.
    input_kind: ClassVar[str] = "gray"
    #: Smallest image (height, width) in pixels the backend accepts.
    min_size_px: ClassVar[tuple[int, int]] = (8, 8)

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self._prev_input: np.ndarray | None = None
        self._engine: Any = self._make_engine()

    def _make_engine(self) -> Any:
        """The OpenCV object, made once per instance (None for function-style methods)."""
        return None

    @abstractmethod
    def _flow(self, prev: np.ndarray, nxt: np.ndarray) -> FlowField:
        """Flow between two converted, validated images of one size."""

    def _prepare(self, image: ImageLike, what: str, *, keep: bool = False) -> np.ndarray:
        arr = check_image(image, f"{self.name}: {what}")
        min_h, min_w = self.min_size_px
        if arr.shape[0] < min_h or arr.shape[1] < min_w:
            raise ShapeError(f"{self.name}: {what}: expected at least {min_w}x{min_h} pixels, "
                             f"got {arr.shape[1]}x{arr.shape[0]}")
        out = as_gray(image, what) if self.input_kind == "gray" else as_bgr(image, what)
        if keep and np.may_share_memory(out, arr):
            out = out.copy()  # kept across frames: the caller (or its Frame) may reuse the buffer
        return out

    def compute(self, prev: ImageLike, nxt: ImageLike) -> FlowField:
        """Flow from ``prev`` to ``nxt`` (frames or uint8 gray / BGR arrays of one size)."""
        self.check_pair(prev, nxt)
        return self._flow(self._prepare(prev, "prev"), self._prepare(nxt, "next"))

    def update(self, frame: ImageLike) -> FlowField | None:
        """Flow from the previous frame to ``frame``; None for the first frame.

        A frame of another size than the previous one raises :class:`ShapeError` and starts
        the stream again from that frame.
        """
        cur = self._prepare(frame, "frame", keep=True)
        prev, self._prev_input = self._prev_input, cur
        if prev is None:
            return None
        if prev.shape != cur.shape:
            raise ShapeError(f"{self.name}: frame is {cur.shape[1]}x{cur.shape[0]} but the previous frame was "
                             f"{prev.shape[1]}x{prev.shape[0]}; frames of one stream must have one size")
        return self._flow(prev, cur)

    def reset(self) -> None:
        super().reset()
        self._prev_input = None


# --------------------------------------------------------------------------------------------
# Flight backends
# --------------------------------------------------------------------------------------------


@FLOW_BACKENDS.register("farneback")
class FarnebackFlow(OpenCVDenseBackend):
    """Gunnar Farneback's polynomial-expansion flow (``cv2.calcOpticalFlowFarneback``).

    Defaults are the study's parameters.
    """

    summary: ClassVar[str] = "Farneback polynomial expansion (the study's dense method and parameters)"
    input_kind: ClassVar[str] = "gray"

    class Settings(Settings):
        pyr_scale: float = Field(0.5, gt=0.0, lt=1.0,
                                 description="Scale between pyramid levels; 0.5 = each level half the previous")
        levels: int = Field(3, ge=1, le=12, description="Pyramid levels, the full-resolution image included")
        winsize: int = Field(15, ge=3, le=255,
                             description="Averaging window side, pixels; larger is more robust to noise and "
                                         "finds faster motion but blurs the flow field")
        iterations: int = Field(3, ge=1, le=100, description="Iterations at each pyramid level")
        poly_n: Literal[5, 7] = Field(5, description="Neighbourhood for the polynomial expansion, pixels (5 or 7)")
        poly_sigma: float = Field(1.2, gt=0.0, le=10.0,
                                  description="Gaussian sigma smoothing the derivatives of the expansion "
                                              "(about 1.1 for poly_n 5, 1.5 for poly_n 7)")
        gaussian_window: bool = Field(False, description="Gaussian instead of box averaging window "
                                                         "(cv2 OPTFLOW_FARNEBACK_GAUSSIAN; the study used flags 0)")

    def _flow(self, prev: np.ndarray, nxt: np.ndarray) -> FlowField:
        import cv2

        s = self.settings
        flags = cv2.OPTFLOW_FARNEBACK_GAUSSIAN if s.gaussian_window else 0
        flow = cv2.calcOpticalFlowFarneback(prev, nxt, None, s.pyr_scale, s.levels, s.winsize, s.iterations,
                                            s.poly_n, s.poly_sigma, flags)
        return self.wrap(flow, self.name)


@FLOW_BACKENDS.register("dense_lk")
class DenseLKFlow(OpenCVDenseBackend):
    """Lucas-Kanade on a regular grid, interpolated edge-aware to every pixel.

    The algorithm of ``cv2.optflow.calcOpticalFlowSparseToDense`` (same grid, same
    Lucas-Kanade call, same EdgeAwareInterpolator settings: identical output), run step by step
    so that two of its failure modes become visible results instead of errors or memory faults:

    * fewer than ``k`` grid points tracked: OpenCV's interpolator reads out of bounds
      (valgrind) and returns garbage; here ``k`` is lowered to the number of matches;
    * fewer than ``min_matches`` tracked (a textureless view such as clear sky): OpenCV
      raises; here the result is zero flow with ``confidence`` zero everywhere.

    The interpolator is made once per instance; ``confidence`` is None for normal results.
    """

    summary: ClassVar[str] = "Dense Lucas-Kanade: LK on a grid, edge-aware interpolation (OpenCV SparseToDense)"
    # Gray, not colour, for the interpolator's edges too: on the four Middlebury pairs colour
    # changed the EPE by -0.03..+0.035 px and cost time (measured 2025-12, OpenCV 5.1).
    input_kind: ClassVar[str] = "gray"
    #: 128 grid points at the default step 8 need about 96x96 pixels (valgrind-checked).
    min_size_px: ClassVar[tuple[int, int]] = (32, 32)

    _LK_WINDOW_PX = 21          # what calcOpticalFlowSparseToDense uses
    _LK_MAX_LEVEL = 3
    _LK_MAX_ITERATIONS = 30
    _LK_EPSILON_PX = 0.01
    _MAX_GRID_POINTS = 32767    # OpenCV doubles the step until the grid has at most SHRT_MAX points

    class Settings(Settings):
        grid_step: int = Field(8, ge=2, le=256,
                               description="Spacing of the Lucas-Kanade grid, pixels; smaller is finer and slower")
        k: int = Field(128, ge=4, le=4096,
                       description="Nearest matches used to fit each locally affine model in the interpolation")
        sigma: float = Field(0.05, gt=1e-5, le=100.0,
                             description="How fast the affine-fit weights fall off; higher keeps detail, lower "
                                         "removes noise")
        use_post_proc: bool = Field(True, description="Smooth the interpolated flow with the fast global smoother")
        fgs_lambda: float = Field(500.0, gt=1.0, le=1e6, description="Fast global smoother strength (lambda)")
        fgs_sigma: float = Field(1.5, gt=0.0, le=100.0, description="Fast global smoother colour sigma")
        min_matches: int = Field(16, ge=4, le=4096,
                                 description="Fewest tracked grid points to interpolate from; fewer gives zero flow "
                                             "with zero confidence")

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self._grid_cache: tuple[tuple[int, int], np.ndarray] | None = None

    def _make_engine(self) -> Any:
        import cv2

        s = self.settings
        interp = cv2.ximgproc.createEdgeAwareInterpolator()
        interp.setK(s.k)
        interp.setSigma(s.sigma)
        interp.setUsePostProcessing(s.use_post_proc)
        interp.setFGSLambda(s.fgs_lambda)
        interp.setFGSSigma(s.fgs_sigma)
        return interp

    def _grid(self, shape: tuple[int, int]) -> np.ndarray:
        if self._grid_cache is not None and self._grid_cache[0] == shape:
            return self._grid_cache[1]
        h, w = shape
        step = self.settings.grid_step
        while (w // step) * (h // step) > self._MAX_GRID_POINTS:
            step *= 2
        ys, xs = np.mgrid[0:h:step, 0:w:step]
        grid = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float32)
        self._grid_cache = (shape, grid)
        return grid

    def _flow(self, prev: np.ndarray, nxt: np.ndarray) -> FlowField:
        import cv2

        grid = self._grid(prev.shape)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, self._LK_MAX_ITERATIONS, self._LK_EPSILON_PX)
        moved, status, _ = cv2.calcOpticalFlowPyrLK(prev, nxt, grid, None,
                                                    winSize=(self._LK_WINDOW_PX, self._LK_WINDOW_PX),
                                                    maxLevel=self._LK_MAX_LEVEL, criteria=criteria)
        ok = status.reshape(-1).astype(bool)
        n_matches = int(ok.sum())
        h, w = prev.shape
        if n_matches < self.settings.min_matches:
            logger.debug("%s: only %d of %d grid points tracked; returning zero-confidence flow",
                         self.name, n_matches, len(grid))
            return FlowField(np.zeros((h, w, 2), np.float32), np.zeros((h, w), np.float32), self.name)
        self._engine.setK(min(self.settings.k, n_matches))
        flow = self._engine.interpolate(prev, grid[ok], nxt, moved.reshape(-1, 2)[ok])
        return self.wrap(flow, self.name)


@FLOW_BACKENDS.register("rlof")
class RLOFFlow(OpenCVDenseBackend):
    """Robust local optical flow on a grid, interpolated to every pixel
    (``cv2.optflow.DenseRLOFOpticalFlow``, the object behind ``calcOpticalFlowDenseRLOF``).

    Defaults are those of ``calcOpticalFlowDenseRLOF`` (no forward-backward filtering, EPIC
    interpolation with lambda 100); the object is built once with them.  Needs BGR input for
    the cross-based support region, so gray input is expanded to three channels.
    """

    summary: ClassVar[str] = "Robust local optical flow on a grid + edge-aware interpolation (OpenCV DenseRLOF)"
    input_kind: ClassVar[str] = "bgr"
    #: Smaller images crash, hang (32 px high) or read out of bounds in OpenCV 5.1 at the default
    #: settings (valgrind-checked); other settings add the grid rule of :meth:`_check_grid`.
    min_size_px: ClassVar[tuple[int, int]] = (96, 96)

    class Settings(Settings):
        grid_step: int = Field(6, ge=1, le=64, description="Spacing of the grid of RLOF motion vectors, pixels")
        forward_backward_threshold: float = Field(
            0.0, ge=0.0, le=100.0,
            description="Drop grid vectors whose forward-backward error exceeds this, pixels; 0 = no check "
                        "(the check doubles the local-flow time)")
        interpolation: Literal["epic", "geo"] = Field(
            "epic", description="Dense interpolation: 'epic' edge-preserving (EPIC) or 'geo' geodesic (faster)")
        epic_k: int = Field(128, ge=4, le=4096, description="EPIC: nearest matches per locally affine fit")
        epic_sigma: float = Field(0.05, gt=0.0, le=100.0, description="EPIC: fall-off of the affine-fit weights")
        epic_lambda: float = Field(100.0, gt=0.0, le=1e6, description="EPIC: regularisation of the affine fits")
        use_post_proc: bool = Field(True, description="Smooth the dense flow with the fast global smoother")
        fgs_lambda: float = Field(500.0, gt=1.0, le=1e6, description="Fast global smoother strength (lambda)")
        fgs_sigma: float = Field(1.5, gt=0.0, le=100.0, description="Fast global smoother colour sigma")
        use_variational_refinement: bool = Field(False, description="Refine the dense flow variationally (slower)")
        max_level: int = Field(4, ge=0, le=8, description="RLOF pyramid levels above the full-resolution image")
        max_iterations: int = Field(30, ge=1, le=1000, description="Most RLOF iterations per pyramid level")
        small_win_size_px: int = Field(9, ge=3, le=255,
                                       description="Smallest RLOF support window side, pixels")
        large_win_size_px: int = Field(21, ge=3, le=255,
                                       description="Largest RLOF support window side, pixels (cross-based region)")
        support_region: Literal["cross", "fixed"] = Field(
            "cross", description="'cross': adaptive cross-based support region (needs colour); 'fixed': square")
        solver: Literal["bilinear", "standard"] = Field(
            "bilinear", description="RLOF solver: 'bilinear' equation system or 'standard' iterative")
        use_illumination_model: bool = Field(True, description="Model brightness changes between the frames")
        use_global_motion_prior: bool = Field(True, description="Initialise the local flow from a global motion "
                                                                "estimate")
        min_eigen_value: float = Field(1e-4, gt=0.0, le=1.0,
                                       description="Grid points with a smaller gradient-matrix eigenvalue are untrackable")

        @model_validator(mode="after")
        def _windows_ordered(self) -> RLOFFlow.Settings:
            if self.small_win_size_px > self.large_win_size_px:
                raise ValueError(f"small_win_size_px ({self.small_win_size_px}) must not exceed "
                                 f"large_win_size_px ({self.large_win_size_px})")
            return self

    def _make_engine(self) -> Any:
        import cv2

        s = self.settings
        param = cv2.optflow.RLOFOpticalFlowParameter_create()
        param.setMaxLevel(s.max_level)
        param.setMaxIteration(s.max_iterations)
        param.setSmallWinSize(s.small_win_size_px)
        param.setLargeWinSize(s.large_win_size_px)
        param.setSupportRegionType(cv2.optflow.SR_CROSS if s.support_region == "cross" else cv2.optflow.SR_FIXED)
        param.setSolverType(cv2.optflow.ST_BILINEAR if s.solver == "bilinear" else cv2.optflow.ST_STANDART)
        param.setUseIlluminationModel(s.use_illumination_model)
        param.setUseGlobalMotionPrior(s.use_global_motion_prior)
        param.setMinEigenValue(s.min_eigen_value)
        interp = cv2.optflow.INTERP_EPIC if s.interpolation == "epic" else cv2.optflow.INTERP_GEO
        ric_sp_size, ric_slic_type = 15, 100  # unused with EPIC / GEO; OpenCV's defaults
        return cv2.optflow.DenseRLOFOpticalFlow_create(
            param, s.forward_backward_threshold, (s.grid_step, s.grid_step), interp, s.epic_k, s.epic_sigma,
            s.epic_lambda, ric_sp_size, ric_slic_type, s.use_post_proc, s.fgs_lambda, s.fgs_sigma,
            s.use_variational_refinement)

    def _check_grid(self, shape: tuple[int, ...]) -> None:
        """EPIC needs enough grid vectors: with fewer than about twice ``epic_k`` OpenCV reads
        out of bounds (valgrind, 72x72 at the defaults); this rule is what 96x96 satisfies."""
        s = self.settings
        if s.interpolation != "epic" or (s.grid_step == 1 and s.forward_backward_threshold <= 0):
            return
        h, w = shape[:2]
        n_grid = len(range(s.grid_step // 2, h, s.grid_step)) * len(range(s.grid_step // 2, w, s.grid_step))
        if n_grid < 2 * s.epic_k:
            raise ShapeError(
                f"{self.name}: a {w}x{h} image gives {n_grid} grid vectors at grid_step {s.grid_step}; EPIC "
                f"interpolation with epic_k {s.epic_k} needs at least {2 * s.epic_k}: use a larger image, a smaller "
                f"grid_step or epic_k, or interpolation 'geo'")

    def _flow(self, prev: np.ndarray, nxt: np.ndarray) -> FlowField:
        self._check_grid(prev.shape)
        return self.wrap(self._engine.calc(prev, nxt, None), self.name)


#: DIS setting -> name of the OpenCV setter.
_DIS_OVERRIDES = {
    "finest_scale": "setFinestScale",
    "patch_size": "setPatchSize",
    "patch_stride": "setPatchStride",
    "gradient_descent_iterations": "setGradientDescentIterations",
    "variational_refinement_iterations": "setVariationalRefinementIterations",
    "use_mean_normalization": "setUseMeanNormalization",
    "use_spatial_propagation": "setUseSpatialPropagation",
}


@FLOW_BACKENDS.register("dis")
class DISFlow(OpenCVDenseBackend):
    """Dense inverse search (``cv2.DISOpticalFlow``), from one of OpenCV's presets.

    The overrides are None by default, which keeps the preset's value.  The OpenCV object is
    made once per instance.
    """

    summary: ClassVar[str] = "Dense inverse search (OpenCV DIS), preset 'fast' unless set"
    input_kind: ClassVar[str] = "gray"
    #: Smaller images crash or read out of bounds in OpenCV 5.1 (valgrind-checked).
    min_size_px: ClassVar[tuple[int, int]] = (32, 32)

    class Settings(Settings):
        preset: Literal["ultrafast", "fast", "medium"] = Field(
            "fast", description="OpenCV preset: 'ultrafast', 'fast' or 'medium' (slower, more accurate)")
        finest_scale: int | None = Field(None, ge=0, le=6,
                                         description="Finest pyramid level computed (0 = full resolution); "
                                                     "None = the preset's")
        patch_size: int | None = Field(None, ge=4, le=32, description="Patch side, pixels; None = the preset's")
        patch_stride: int | None = Field(None, ge=1, le=32,
                                         description="Distance between patches, pixels (at most patch_size); "
                                                     "None = the preset's")
        gradient_descent_iterations: int | None = Field(None, ge=1, le=1000,
                                                        description="Gradient-descent iterations per patch; "
                                                                    "None = the preset's")
        variational_refinement_iterations: int | None = Field(None, ge=0, le=1000,
                                                              description="Variational refinement iterations per "
                                                                          "scale (0 = none); None = the preset's")
        use_mean_normalization: bool | None = Field(None, description="Normalise patch means (robust to "
                                                                      "brightness change); None = the preset's")
        use_spatial_propagation: bool | None = Field(None, description="Propagate good patch displacements to "
                                                                       "neighbours; None = the preset's")

    def _make_engine(self) -> Any:
        import cv2

        s = self.settings
        preset = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
                  "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}[s.preset]
        dis = cv2.DISOpticalFlow_create(preset)
        for field, setter in _DIS_OVERRIDES.items():
            value = getattr(s, field)
            if value is not None:
                getattr(dis, setter)(value)
        if dis.getPatchStride() > dis.getPatchSize():
            key = f"{self.name}.patch_stride"
            raise ConfigError(f"{key}: expected at most patch_size ({dis.getPatchSize()}), "
                              f"got {dis.getPatchStride()}", key=key)
        return dis

    def _flow(self, prev: np.ndarray, nxt: np.ndarray) -> FlowField:
        return self.wrap(self._engine.calc(prev, nxt, None), self.name)


def _dis_variant(default_preset: str) -> type[Settings]:
    """DIS settings whose only difference is the default preset."""

    class VariantSettings(DISFlow.Settings):
        preset: Literal["ultrafast", "fast", "medium"] = Field(
            default_preset, description="OpenCV preset: 'ultrafast', 'fast' or 'medium' (slower, more accurate)")

    VariantSettings.__name__ = VariantSettings.__qualname__ = f"DIS{default_preset.capitalize()}Settings"
    return VariantSettings


@FLOW_BACKENDS.register("dis_ultrafast")
class DISUltrafastFlow(DISFlow):
    """:class:`DISFlow` with the ``ultrafast`` preset by default."""

    summary: ClassVar[str] = "Dense inverse search, preset 'ultrafast' (fastest, coarsest)"
    Settings = _dis_variant("ultrafast")  # type: ignore[assignment]


@FLOW_BACKENDS.register("dis_fast")
class DISFastFlow(DISFlow):
    """:class:`DISFlow` with the ``fast`` preset by default."""

    summary: ClassVar[str] = "Dense inverse search, preset 'fast'"
    Settings = _dis_variant("fast")  # type: ignore[assignment]


@FLOW_BACKENDS.register("dis_medium")
class DISMediumFlow(DISFlow):
    """:class:`DISFlow` with the ``medium`` preset by default."""

    summary: ClassVar[str] = "Dense inverse search, preset 'medium' (slower, more accurate)"
    Settings = _dis_variant("medium")  # type: ignore[assignment]


# --------------------------------------------------------------------------------------------
# Reference-only backends
# --------------------------------------------------------------------------------------------


@FLOW_BACKENDS.register("tvl1")
class TVL1Flow(OpenCVDenseBackend):
    """Dual TV-L1 variational flow (``cv2.optflow.DualTVL1OpticalFlow``); reference only."""

    summary: ClassVar[str] = "Dual TV-L1 variational flow (accurate, slow; reference only)"
    reference_only: ClassVar[bool] = True
    input_kind: ClassVar[str] = "gray"

    class Settings(Settings):
        tau: float = Field(0.25, gt=0.0, le=0.25, description="Time step of the numerical scheme (stable up to 0.25)")
        data_weight: float = Field(0.15, gt=0.0, le=100.0,
                                   description="Weight of the data term against smoothness (cv2 lambda); "
                                               "smaller gives smoother flow")
        theta: float = Field(0.3, gt=0.0, le=10.0, description="Tightness of the coupling between the two "
                                                               "sub-problems")
        scales: int = Field(5, ge=1, le=12, description="Pyramid scales (cv2 nscales)")
        warps: int = Field(5, ge=1, le=50, description="Warpings per scale")
        epsilon: float = Field(0.01, gt=0.0, le=10.0, description="Stopping threshold of the inner iterations")
        inner_iterations: int = Field(30, ge=1, le=1000, description="Inner iterations per warping")
        outer_iterations: int = Field(10, ge=1, le=1000, description="Outer iterations per warping")
        scale_step: float = Field(0.8, gt=0.0, lt=1.0, description="Scale between pyramid levels")
        gamma: float = Field(0.0, ge=0.0, le=100.0, description="Weight of the illumination-change term (0 = none)")
        median_filtering: Literal[1, 3, 5] = Field(5, description="Median filter side applied to the flow "
                                                                  "(1 = none)")

    def _make_engine(self) -> Any:
        import cv2

        s = self.settings
        return cv2.optflow.DualTVL1OpticalFlow_create(
            s.tau, s.data_weight, s.theta, s.scales, s.warps, s.epsilon, s.inner_iterations, s.outer_iterations,
            s.scale_step, s.gamma, s.median_filtering, False)

    def _flow(self, prev: np.ndarray, nxt: np.ndarray) -> FlowField:
        return self.wrap(self._engine.calc(prev, nxt, None), self.name)


@FLOW_BACKENDS.register("deepflow")
class DeepFlow(OpenCVDenseBackend):
    """DeepFlow variational flow (``cv2.optflow.createOptFlow_DeepFlow``); reference only.

    OpenCV's Python binding exposes no parameters, so there are no settings.
    """

    summary: ClassVar[str] = "DeepFlow variational flow (slow; reference only)"
    reference_only: ClassVar[bool] = True
    input_kind: ClassVar[str] = "gray"

    class Settings(Settings):
        pass

    def _make_engine(self) -> Any:
        import cv2

        return cv2.optflow.createOptFlow_DeepFlow()

    def _flow(self, prev: np.ndarray, nxt: np.ndarray) -> FlowField:
        return self.wrap(self._engine.calc(prev, nxt, None), self.name)


@FLOW_BACKENDS.register("pcaflow")
class PCAFlow(OpenCVDenseBackend):
    """PCA-Flow (``cv2.optflow.createOptFlow_PCAFlow``): sparse matches fitted with a
    low-dimensional flow basis; reference only.

    OpenCV's Python binding exposes no parameters, so there are no settings.  On a view with
    nothing to track (OpenCV raises for an empty point set) the result is zero flow with
    ``confidence`` zero everywhere.
    """

    summary: ClassVar[str] = "PCA-Flow: sparse matches fitted by a flow basis (reference only)"
    reference_only: ClassVar[bool] = True
    input_kind: ClassVar[str] = "gray"
    #: Smaller images write out of bounds in OpenCV 5.1 (valgrind-checked).
    min_size_px: ClassVar[tuple[int, int]] = (64, 64)

    class Settings(Settings):
        pass

    def _make_engine(self) -> Any:
        import cv2

        return cv2.optflow.createOptFlow_PCAFlow()

    def _flow(self, prev: np.ndarray, nxt: np.ndarray) -> FlowField:
        import cv2

        try:
            flow = self._engine.calc(prev, nxt, None)
        except cv2.error as exc:
            # OpenCV's PCAFlow tracks its points with Lucas-Kanade and asserts on an empty set
            # when none survive (a textureless view); anything else is a real error.
            if "checkVector" not in str(exc):
                raise
            logger.debug("%s: no trackable points; returning zero-confidence flow", self.name)
            h, w = prev.shape[:2]
            return FlowField(np.zeros((h, w, 2), np.float32), np.zeros((h, w), np.float32), self.name)
        return self.wrap(flow, self.name)
