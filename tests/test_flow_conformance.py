"""One conformance suite for every registered flow backend.

Each test is parametrised over ``FLOW_BACKENDS.names()``, so a newly registered backend is
tested without editing this file.  Images are small (96x128) so that the reference-only
methods keep the suite fast.  The last section holds checks that only make sense for one
backend (equality with the OpenCV call it wraps, its defaults).
"""

from __future__ import annotations

import typing
from functools import lru_cache

import annotated_types
import numpy as np
import pytest
from pydantic import ValidationError

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.flow.base import FLOW_BACKENDS, DenseFlowBackend, SparseFlowBackend
from flowavoid.settings import Settings
from flowavoid.testing import shift_image, textured_image
from flowavoid.types import FlowField, Frame, SparseFlow

NAMES = FLOW_BACKENDS.names()
HEIGHT_PX, WIDTH_PX = 96, 128
SHIFT_PX = (2.5, -1.5)
#: Pixels ignored at each border when scoring the synthetic shift: the shifted image's border
#: is reflected, not shifted, so no method can recover the flow there.
MARGIN_PX = 16

#: Largest mean |flow| on identical frames, px.  Methods that fit polynomials or patches give
#: exactly 0 on identical input; Farneback's box-filtered polynomial expansion leaves about
#: 0.002 px of numerical noise (measured on seeds 0-3), so it gets a little more.
ZERO_FLOW_TOL_PX = {"farneback": 0.01}
ZERO_FLOW_DEFAULT_TOL_PX = 0.005

#: Largest mean endpoint error on the interior for the (2.5, -1.5) px shift of a 96x128
#: texture.  Each is 2-4x the worst mean EPE measured on seeds 0-3 (OpenCV 5.1), and all are
#: far below what a broken backend gives (zero flow: 2.9 px; x/y swapped: 5.7 px):
TRANSLATION_EPE_TOL_PX = {
    "farneback": 0.10,      # measured <= 0.041: polynomial expansion, smooth over 15 px windows
    "dense_lk": 0.05,       # <= 0.007: LK converges exactly on pure translation, interpolation is affine
    "rlof": 0.12,           # <= 0.040: EPIC interpolation leaves a few outliers near texture edges
    "dis": 0.30,            # <= 0.140: patches matched only down to 1/4 resolution (finest scale 2)
    "dis_fast": 0.30,       # same as dis
    "dis_ultrafast": 0.30,  # <= 0.116: as fast, without variational refinement
    "dis_medium": 0.10,     # <= 0.030: down to 1/2 resolution, with refinement
    "tvl1": 0.06,           # <= 0.018: variational, converges on translation
    "deepflow": 0.06,       # <= 0.018: variational
    "pcaflow": 0.25,        # <= 0.096: flow constrained to a damped low-frequency basis
}
#: For a backend registered later without an entry: loose, still 10x below a broken result.
TRANSLATION_DEFAULT_EPE_TOL_PX = 0.25
#: Sparse backends: median and 90th-percentile per-point endpoint error of valid points
#: (pyrlk measured <= 0.028 and <= 0.171 on seeds 0-3; LK stops at 0.03 px steps, 10 iterations).
SPARSE_MEDIAN_TOL_PX = 0.10
SPARSE_P90_TOL_PX = 0.40
SPARSE_MIN_VALID_POINTS = 20


@lru_cache(maxsize=None)
def _pair(seed: int = 1, height: int = HEIGHT_PX, width: int = WIDTH_PX) -> tuple[np.ndarray, np.ndarray]:
    a = textured_image(height, width, seed=seed)
    b = shift_image(a, *SHIFT_PX)
    a.flags.writeable = False  # shared between tests: any in-place write raises
    b.flags.writeable = False
    return a, b


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def _as_input(image: np.ndarray, form: str) -> np.ndarray | Frame:
    if form == "bgr":
        return image
    if form == "gray":
        return _gray(image)
    return Frame(image)


def _min_size(name: str) -> tuple[int, int]:
    return FLOW_BACKENDS.get(name).min_size_px


def _translation_error(result: FlowField | SparseFlow) -> tuple[float, ...]:
    if isinstance(result, FlowField):
        inner = result.flow[MARGIN_PX:-MARGIN_PX, MARGIN_PX:-MARGIN_PX]
        return (float(np.hypot(inner[..., 0] - SHIFT_PX[0], inner[..., 1] - SHIFT_PX[1]).mean()),)
    valid = result.valid()
    d = valid.displacement
    err = np.hypot(d[:, 0] - SHIFT_PX[0], d[:, 1] - SHIFT_PX[1])
    return float(np.median(err)), float(np.percentile(err, 90)), float(len(valid))


def _check_translation(name: str, result: FlowField | SparseFlow) -> None:
    errors = _translation_error(result)
    if isinstance(result, FlowField):
        tol = TRANSLATION_EPE_TOL_PX.get(name, TRANSLATION_DEFAULT_EPE_TOL_PX)
        assert errors[0] < tol, f"{name}: mean EPE {errors[0]:.3f} px, tolerance {tol} px"
    else:
        median, p90, n_valid = errors
        assert n_valid >= SPARSE_MIN_VALID_POINTS, f"{name}: only {n_valid:.0f} valid points"
        assert median < SPARSE_MEDIAN_TOL_PX, f"{name}: median error {median:.3f} px"
        assert p90 < SPARSE_P90_TOL_PX, f"{name}: 90th-percentile error {p90:.3f} px"


def _check_output(name: str, result: object, shape: tuple[int, int]) -> None:
    cls = FLOW_BACKENDS.get(name)
    if cls.kind == "dense":
        assert isinstance(result, FlowField), f"{name}: expected a FlowField, got {type(result).__name__}"
        assert result.flow.shape == (*shape, 2)
        assert result.flow.dtype == np.float32
        assert np.all(np.isfinite(result.flow))
        assert result.backend == name
        if result.confidence is not None:
            assert result.confidence.shape == shape
            assert np.all((result.confidence >= 0) & (result.confidence <= 1))
    else:
        assert isinstance(result, SparseFlow), f"{name}: expected a SparseFlow, got {type(result).__name__}"
        assert result.status.dtype == bool
        assert result.error is not None and result.error.dtype == np.float32
        assert result.backend == name
        valid = result.valid()
        h, w = shape
        assert np.all((valid.next_points >= 0) & (valid.next_points <= [w - 1, h - 1]))


# --------------------------------------------------------------------------------------------
# The interface
# --------------------------------------------------------------------------------------------


def test_registry_holds_the_builtin_backends() -> None:
    expected = {"pyrlk", "farneback", "dense_lk", "rlof", "dis", "dis_ultrafast", "dis_fast", "dis_medium",
                "tvl1", "deepflow", "pcaflow"}
    assert expected <= set(NAMES)
    assert {n for n in NAMES if FLOW_BACKENDS.get(n).reference_only} >= {"tvl1", "deepflow", "pcaflow"}
    flight = {"pyrlk", "farneback", "dense_lk", "rlof", "dis", "dis_ultrafast", "dis_fast", "dis_medium"}
    assert not any(FLOW_BACKENDS.get(n).reference_only for n in flight)


@pytest.mark.parametrize("name", NAMES)
def test_declares_its_interface(name: str) -> None:
    cls = FLOW_BACKENDS.get(name)
    assert cls.registry_name == name
    assert cls.kind in ("dense", "sparse")
    assert issubclass(cls, DenseFlowBackend if cls.kind == "dense" else SparseFlowBackend)
    assert isinstance(cls.summary, str) and cls.summary.strip() and "\n" not in cls.summary
    assert isinstance(cls.reference_only, bool)
    assert issubclass(cls.Settings, Settings)
    for field_name, field in cls.Settings.model_fields.items():
        assert field.description, f"{name}.{field_name} has no description"
    backend = cls()
    assert backend.name == name


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("form", ["bgr", "gray", "frame"])
def test_output_layout(name: str, form: str) -> None:
    a, b = _pair()
    result = FLOW_BACKENDS.create(name).compute(_as_input(a, form), _as_input(b, form))
    _check_output(name, result, (HEIGHT_PX, WIDTH_PX))


@pytest.mark.parametrize("name", NAMES)
def test_zero_flow_on_identical_frames(name: str) -> None:
    a, _ = _pair()
    result = FLOW_BACKENDS.create(name).compute(a, a.copy())
    if isinstance(result, FlowField):
        tol = ZERO_FLOW_TOL_PX.get(name, ZERO_FLOW_DEFAULT_TOL_PX)
        assert float(result.magnitude.mean()) < tol
    else:
        valid = result.valid()
        assert len(valid) >= SPARSE_MIN_VALID_POINTS
        assert float(np.abs(valid.displacement).max()) < 0.05


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("form", ["bgr", "gray", "frame"])
def test_recovers_a_known_shift(name: str, form: str) -> None:
    a, b = _pair()
    result = FLOW_BACKENDS.create(name).compute(_as_input(a, form), _as_input(b, form))
    _check_translation(name, result)


@pytest.mark.parametrize("name", NAMES)
def test_frame_and_array_inputs_agree(name: str) -> None:
    a, b = _pair()
    backend = FLOW_BACKENDS.create(name)
    from_arrays = backend.compute(a, b)
    from_frames = backend.compute(Frame(a, 0.0, 0), Frame(b, 1 / 30, 1))
    if isinstance(from_arrays, FlowField):
        np.testing.assert_array_equal(from_arrays.flow, from_frames.flow)
    else:
        np.testing.assert_array_equal(from_arrays.next_points, from_frames.next_points)
        np.testing.assert_array_equal(from_arrays.status, from_frames.status)


@pytest.mark.parametrize("name", NAMES)
def test_textureless_frames_give_no_motion(name: str) -> None:
    """A view with nothing to track (clear sky) must neither raise nor invent motion."""
    flat = np.full((HEIGHT_PX, WIDTH_PX, 3), 128, np.uint8)
    edge = flat.copy()
    edge[:, : WIDTH_PX // 2] = 40  # one straight edge: the aperture problem, no corner
    backend = FLOW_BACKENDS.create(name)
    for image in (flat, edge):
        result = backend.compute(image, image.copy())
        _check_output(name, result, (HEIGHT_PX, WIDTH_PX))
        if isinstance(result, FlowField):
            assert float(result.magnitude.max()) < 1e-3
        else:
            assert len(result.valid()) == 0


@pytest.mark.parametrize("name", NAMES)
def test_never_modifies_its_inputs(name: str) -> None:
    a, b = (x.copy() for x in _pair())
    ga, gb = _gray(a), _gray(b)
    copies = [x.copy() for x in (a, b, ga, gb)]
    backend = FLOW_BACKENDS.create(name)
    backend.compute(a, b)
    backend.compute(ga, gb)
    backend.update(a)
    backend.update(b)
    for original, copy in zip((a, b, ga, gb), copies):
        np.testing.assert_array_equal(original, copy)


@pytest.mark.parametrize("name", NAMES)
def test_never_sets_opencv_threads(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    import cv2

    def forbidden(n: int) -> None:
        raise AssertionError(f"{name} called cv2.setNumThreads({n}); the caller decides threads")

    monkeypatch.setattr(cv2, "setNumThreads", forbidden)
    a, b = _pair()
    backend = FLOW_BACKENDS.create(name)
    backend.compute(a, b)
    backend.update(a)
    backend.update(b)


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_rejects_frames_of_different_sizes(name: str) -> None:
    a, _ = _pair()
    other = textured_image(HEIGHT_PX + 8, WIDTH_PX, seed=2)
    with pytest.raises(ShapeError, match=rf"{WIDTH_PX}x{HEIGHT_PX}.*{WIDTH_PX}x{HEIGHT_PX + 8}"):
        FLOW_BACKENDS.create(name).compute(a, other)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dtype", [np.float32, np.uint16, np.int8])
def test_rejects_wrong_dtype(name: str, dtype: type) -> None:
    a, b = _pair()
    with pytest.raises(ShapeError, match="uint8"):
        FLOW_BACKENDS.create(name).compute(a.astype(dtype), b)
    with pytest.raises(ShapeError, match="uint8"):
        FLOW_BACKENDS.create(name).compute(a, b.astype(dtype))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("shape", [(HEIGHT_PX * WIDTH_PX,), (HEIGHT_PX, WIDTH_PX, 4), (HEIGHT_PX, WIDTH_PX, 2),
                                   (2, HEIGHT_PX, WIDTH_PX, 3)])
def test_rejects_wrong_ndim_or_channels(name: str, shape: tuple[int, ...]) -> None:
    bad = np.zeros(shape, np.uint8)
    with pytest.raises(ShapeError, match="expected"):
        FLOW_BACKENDS.create(name).compute(bad, bad)


@pytest.mark.parametrize("name", NAMES)
def test_rejects_non_arrays(name: str) -> None:
    a, _ = _pair()
    with pytest.raises(ShapeError, match="numpy array"):
        FLOW_BACKENDS.create(name).compute(a.tolist(), a)


@pytest.mark.parametrize("name", NAMES)
def test_rejects_images_below_its_minimum_size(name: str) -> None:
    min_h, min_w = _min_size(name)
    backend = FLOW_BACKENDS.create(name)
    for h, w in ((min_h - 1, min_w), (min_h, min_w - 1), (4, 4)):
        img = textured_image(max(h, 1), max(w, 1), seed=3)
        with pytest.raises(ShapeError, match="at least"):
            backend.compute(img, img)
        with pytest.raises(ShapeError, match="at least"):
            backend.update(img)


@pytest.mark.parametrize("name", NAMES)
def test_works_at_its_minimum_size(name: str) -> None:
    min_h, min_w = _min_size(name)
    a = textured_image(min_h, min_w, seed=4)
    result = FLOW_BACKENDS.create(name).compute(a, shift_image(a, 1.0, 0.0))
    _check_output(name, result, (min_h, min_w))


# --------------------------------------------------------------------------------------------
# Streaming
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_update_returns_none_first_then_flow(name: str) -> None:
    a, b = _pair()
    backend = FLOW_BACKENDS.create(name)
    assert backend.update(a) is None
    result = backend.update(b)
    _check_output(name, result, (HEIGHT_PX, WIDTH_PX))
    _check_translation(name, result)
    if isinstance(result, FlowField):
        np.testing.assert_array_equal(result.flow, FLOW_BACKENDS.create(name).compute(a, b).flow)


@pytest.mark.parametrize("name", NAMES)
def test_reset_forgets_the_previous_frame(name: str) -> None:
    a, _ = _pair(seed=1)
    c, d = _pair(seed=2)
    backend = FLOW_BACKENDS.create(name)
    backend.update(a)  # without the reset, the next update would give the flow a -> c
    backend.reset()
    assert backend.update(c) is None
    result = backend.update(d)
    _check_translation(name, result)  # flow c -> d, nothing left of a
    fresh = FLOW_BACKENDS.create(name)
    fresh.update(c)
    expected = fresh.update(d)
    if isinstance(result, FlowField):
        np.testing.assert_array_equal(result.flow, expected.flow)
    else:
        np.testing.assert_array_equal(result.points, expected.points)
        np.testing.assert_array_equal(result.next_points, expected.next_points)


@pytest.mark.parametrize("name", NAMES)
def test_update_rejects_a_size_change_then_restarts(name: str) -> None:
    a, b = _pair()
    big_a, big_b = _pair(seed=5, height=HEIGHT_PX + 16, width=WIDTH_PX + 16)
    backend = FLOW_BACKENDS.create(name)
    backend.update(a)
    with pytest.raises(ShapeError, match="one size"):
        backend.update(big_a)
    _check_translation(name, backend.update(big_b))  # the stream went on from the new size


@pytest.mark.parametrize("name", NAMES)
def test_update_does_not_depend_on_the_callers_buffer(name: str) -> None:
    """A camera may decode every frame into one buffer; the kept frame must be a copy."""
    a, b = _pair()
    buffer = a.copy()
    backend = FLOW_BACKENDS.create(name)
    backend.update(buffer)
    buffer[:] = 0
    result = backend.update(b)
    _check_translation(name, result)


# --------------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------------


def _bad_values(annotation: object, metadata: list[object]) -> list[object]:
    """Values a field must reject: a wrong type, and values just outside its bounds."""
    bad: list[object] = ["not-a-value", [1, 2]]
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) is typing.Literal:
        bad.append(max(v for v in args if isinstance(v, (int, float))) + 1 if all(
            isinstance(v, (int, float)) for v in args) else "no-such-option")
    for m in metadata:
        if isinstance(m, annotated_types.Ge):
            bad.append(m.ge - 1)
        elif isinstance(m, annotated_types.Gt):
            bad.append(m.gt)
        elif isinstance(m, annotated_types.Le):
            bad.append(m.le + 1)
        elif isinstance(m, annotated_types.Lt):
            bad.append(m.lt)
    return bad


@pytest.mark.parametrize("name", NAMES)
def test_settings_reject_unknown_keys(name: str) -> None:
    with pytest.raises(ConfigError, match="no_such_setting") as info:
        FLOW_BACKENDS.create(name, {"no_such_setting": 1})
    assert info.value.key == f"{name}.no_such_setting"
    with pytest.raises(ConfigError, match="no_such_setting"):
        FLOW_BACKENDS.create(name, no_such_setting=1)


@pytest.mark.parametrize("name", NAMES)
def test_settings_reject_bad_values(name: str) -> None:
    fields = FLOW_BACKENDS.get(name).Settings.model_fields
    if not fields:
        pytest.skip(f"{name} has no settings (OpenCV exposes no parameters for it)")
    for field_name, field in fields.items():
        for value in _bad_values(field.annotation, field.metadata):
            with pytest.raises(ConfigError) as info:
                FLOW_BACKENDS.create(name, {field_name: value})
            assert info.value.key == f"{name}.{field_name}", f"{field_name}={value!r}: key {info.value.key!r}"


@pytest.mark.parametrize("name", NAMES)
def test_settings_from_model_mapping_and_overrides_agree(name: str) -> None:
    cls = FLOW_BACKENDS.get(name)
    defaults = cls.Settings()
    assert cls().settings == defaults
    assert cls(defaults).settings == defaults
    assert cls(defaults.model_dump()).settings == defaults
    with pytest.raises(ValidationError):  # settings are frozen
        defaults.__setattr__(next(iter(cls.Settings.model_fields), "x"), None)


# --------------------------------------------------------------------------------------------
# Backend-specific checks: each equals the OpenCV method it wraps, with the defaults it claims
# --------------------------------------------------------------------------------------------


def test_farneback_equals_opencv_with_the_studys_parameters() -> None:
    import cv2

    a, b = _pair()
    s = FLOW_BACKENDS.create("farneback").settings
    assert (s.pyr_scale, s.levels, s.winsize, s.iterations, s.poly_n, s.poly_sigma, s.gaussian_window) == (
        0.5, 3, 15, 3, 5, 1.2, False)
    expected = cv2.calcOpticalFlowFarneback(_gray(a), _gray(b), None, 0.5, 3, 15, 3, 5, 1.2, 0)
    np.testing.assert_array_equal(FLOW_BACKENDS.create("farneback").compute(a, b).flow, expected)


def test_dense_lk_equals_opencv_sparse_to_dense() -> None:
    import cv2

    a, b = _pair()
    backend = FLOW_BACKENDS.create("dense_lk")
    s = backend.settings
    assert (s.grid_step, s.k, s.sigma, s.use_post_proc, s.fgs_lambda, s.fgs_sigma) == (8, 128, 0.05, True, 500.0, 1.5)
    expected = cv2.optflow.calcOpticalFlowSparseToDense(_gray(a), _gray(b))
    np.testing.assert_array_equal(backend.compute(a, b).flow, expected)
    other = FLOW_BACKENDS.create("dense_lk", grid_step=5, k=64, use_post_proc=False)
    expected = cv2.optflow.calcOpticalFlowSparseToDense(_gray(a), _gray(b), None, 5, 64, 0.05, False, 500.0, 1.5)
    np.testing.assert_array_equal(other.compute(a, b).flow, expected)


def test_dense_lk_with_too_few_matches_says_so() -> None:
    a, _ = _pair()
    sky = np.full_like(a, 200)
    sky[40:56, 56:72] = a[40:56, 56:72]  # one small textured patch: a handful of grid points track
    result = FLOW_BACKENDS.create("dense_lk", min_matches=50).compute(sky, sky.copy())
    assert result.confidence is not None and float(result.confidence.max()) == 0.0
    assert float(np.abs(result.flow).max()) == 0.0
    assert FLOW_BACKENDS.create("dense_lk").compute(a, a).confidence is None


def test_rlof_equals_opencv_dense_rlof() -> None:
    import cv2

    a, b = _pair()
    expected = cv2.optflow.calcOpticalFlowDenseRLOF(a, b, None)
    np.testing.assert_array_equal(FLOW_BACKENDS.create("rlof").compute(a, b).flow, expected)
    # gray input is expanded to three channels, which the cross-based support region needs
    ga, gb = _gray(a), _gray(b)
    expected = cv2.optflow.calcOpticalFlowDenseRLOF(cv2.cvtColor(ga, cv2.COLOR_GRAY2BGR),
                                                    cv2.cvtColor(gb, cv2.COLOR_GRAY2BGR), None)
    np.testing.assert_array_equal(FLOW_BACKENDS.create("rlof").compute(ga, gb).flow, expected)


def test_rlof_rejects_a_grid_too_sparse_for_epic() -> None:
    a, b = _pair()
    with pytest.raises(ShapeError, match="grid vectors"):
        FLOW_BACKENDS.create("rlof", grid_step=12).compute(a, b)  # 8x11 = 88 vectors < 2 x 128
    _check_output("rlof", FLOW_BACKENDS.create("rlof", grid_step=12, epic_k=32).compute(a, b), (HEIGHT_PX, WIDTH_PX))
    _check_output("rlof", FLOW_BACKENDS.create("rlof", grid_step=12, interpolation="geo").compute(a, b),
                  (HEIGHT_PX, WIDTH_PX))


@pytest.mark.parametrize(("name", "preset"), [("dis", "fast"), ("dis_fast", "fast"), ("dis_ultrafast", "ultrafast"),
                                              ("dis_medium", "medium")])
def test_dis_variants_equal_opencv_presets(name: str, preset: str) -> None:
    import cv2

    a, b = _pair()
    backend = FLOW_BACKENDS.create(name)
    assert backend.settings.preset == preset
    code = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
            "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}[preset]
    expected = cv2.DISOpticalFlow_create(code).calc(_gray(a), _gray(b), None)
    np.testing.assert_array_equal(backend.compute(a, b).flow, expected)


def test_dis_overrides_reach_opencv_and_none_keeps_the_preset() -> None:
    import cv2

    backend = FLOW_BACKENDS.create("dis", preset="medium", patch_size=12, patch_stride=5,
                                   variational_refinement_iterations=0, use_spatial_propagation=False)
    dis = backend._engine
    assert (dis.getPatchSize(), dis.getPatchStride(), dis.getVariationalRefinementIterations(),
            dis.getUseSpatialPropagation()) == (12, 5, 0, False)
    reference = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    assert dis.getFinestScale() == reference.getFinestScale()
    assert dis.getGradientDescentIterations() == reference.getGradientDescentIterations()
    with pytest.raises(ConfigError, match="patch_stride") as info:
        FLOW_BACKENDS.create("dis", patch_size=6, patch_stride=7)
    assert info.value.key == "dis.patch_stride"


def test_dis_makes_its_opencv_object_once(monkeypatch: pytest.MonkeyPatch) -> None:
    import cv2

    calls = []
    real = cv2.DISOpticalFlow_create
    monkeypatch.setattr(cv2, "DISOpticalFlow_create", lambda *args: calls.append(args) or real(*args))
    a, b = _pair()
    backend = FLOW_BACKENDS.create("dis_ultrafast")
    for _ in range(3):
        backend.compute(a, b)
        backend.update(a)
    assert len(calls) == 1


def test_tvl1_defaults_are_opencvs() -> None:
    import cv2

    reference = cv2.optflow.DualTVL1OpticalFlow_create()
    s = FLOW_BACKENDS.create("tvl1").settings
    assert (s.tau, s.data_weight, s.theta, s.scales, s.warps, s.epsilon, s.inner_iterations, s.outer_iterations,
            s.scale_step, s.gamma, s.median_filtering) == pytest.approx((
                reference.getTau(), reference.getLambda(), reference.getTheta(), reference.getScalesNumber(),
                reference.getWarpingsNumber(), reference.getEpsilon(), reference.getInnerIterations(),
                reference.getOuterIterations(), reference.getScaleStep(), reference.getGamma(),
                reference.getMedianFiltering()))
