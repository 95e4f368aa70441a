"""evaluate_flow on a tiny synthetic data set whose true flow is a known translation."""

import math

import numpy as np
import pytest

from flowavoid.errors import ConfigError, FormatError, SourceError, UnknownNameError
from flowavoid.evaluation.flow_eval import evaluate_flow, parse_names, sparse_endpoint_error
from flowavoid.evaluation.testdata import write_shift_flow_dataset
from flowavoid.flow.base import FLOW_BACKENDS, DenseFlowBackend, SparseFlowBackend, as_gray
from flowavoid.types import SparseFlow

SHIFT = (3.0, 4.0)  # |shift| = 5 px exactly
ZERO, DIS, LK = "_test_eval_zero", "_test_eval_dis", "_test_eval_lk"


class ZeroFlow(DenseFlowBackend):
    """Says nothing moves: its EPE is exactly the true flow's length."""

    calls = 0

    def compute(self, prev, nxt):
        a, _ = self.check_pair(prev, nxt)
        type(self).calls += 1
        return self.wrap(np.zeros((*a.shape[:2], 2), np.float32), self.name)


class DisFlow(DenseFlowBackend):
    """A good dense method (OpenCV DIS, medium preset)."""

    def compute(self, prev, nxt):
        import cv2

        self.check_pair(prev, nxt)
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        return self.wrap(dis.calc(as_gray(prev), as_gray(nxt), None), self.name)


class LKFlow(SparseFlowBackend):
    """Shi-Tomasi corners tracked by pyramidal Lucas-Kanade."""

    def compute(self, prev, nxt, points=None):
        import cv2

        a, b = as_gray(prev), as_gray(nxt)
        if points is None:
            points = cv2.goodFeaturesToTrack(a, 100, 0.01, 5).reshape(-1, 2).astype(np.float32)
        nxt_pts, status, err = cv2.calcOpticalFlowPyrLK(a, b, points.reshape(-1, 1, 2), None)
        return SparseFlow(points, nxt_pts.reshape(-1, 2), status.ravel().astype(bool), err.ravel().astype(np.float32),
                          self.name)


@pytest.fixture
def test_backends(monkeypatch):
    """Register the test backends in a copy of the registry's table, restored afterwards."""
    FLOW_BACKENDS.names()  # load the built-ins into the real table before swapping it
    monkeypatch.setattr(FLOW_BACKENDS, "_members", dict(FLOW_BACKENDS._members))
    FLOW_BACKENDS.register(ZERO)(ZeroFlow)
    FLOW_BACKENDS.register(DIS)(DisFlow)
    FLOW_BACKENDS.register(LK)(LKFlow)


@pytest.fixture
def shift_data(tmp_path):
    return write_shift_flow_dataset(tmp_path / "data", shift_px=SHIFT, n_frames=3)


def test_zero_flow_scores_exactly_the_shift_and_a_good_backend_nearly_zero(test_backends, shift_data):
    out = evaluate_flow(shift_data, "folder", [ZERO, DIS])
    assert set(out) == {"rows", "summary"}
    assert [(r["backend"], r["sequence"]) for r in out["rows"]] == [
        (ZERO, "shift/00000"), (DIS, "shift/00000"), (ZERO, "shift/00001"), (DIS, "shift/00001")]
    for row in out["rows"]:
        assert set(row) == {"backend", "sequence", "epe", "ms"}
        assert isinstance(row["epe"], float) and isinstance(row["ms"], float) and row["ms"] >= 0
        if row["backend"] == ZERO:
            assert row["epe"] == 5.0  # the invalid border (garbage vectors) is not scored
        else:
            assert row["epe"] < 0.2
    assert set(out["summary"]) == {ZERO, DIS}
    assert out["summary"][ZERO] == {"epe": 5.0, "ms": out["summary"][ZERO]["ms"]}
    assert out["summary"][DIS]["epe"] == pytest.approx(np.mean([r["epe"] for r in out["rows"] if r["backend"] == DIS]),
                                                       abs=1e-4)
    dis_ms = sorted(r["ms"] for r in out["rows"] if r["backend"] == DIS)
    assert out["summary"][DIS]["ms"] == pytest.approx(np.median(dis_ms), abs=1e-3)


def test_warm_up_once_then_repeats_timed_calls_per_pair(test_backends, shift_data):
    ZeroFlow.calls = 0
    evaluate_flow(shift_data, "folder", [ZERO], repeats=3)
    assert ZeroFlow.calls == 1 + 2 * 3  # one warm-up, then 3 timed calls for each of the 2 pairs


def test_default_backends_are_the_registered_dense_ones(test_backends, shift_data):
    out = evaluate_flow(shift_data)  # the format is detected
    assert ZERO in out["summary"] and DIS in out["summary"]
    assert LK not in out["summary"]  # sparse backends only when asked for


def test_sparse_backend_is_scored_at_its_tracked_points(test_backends, shift_data):
    out = evaluate_flow(shift_data, "folder", LK)  # a comma-separated string works too
    assert out["summary"][LK]["epe"] < 0.1


def test_sparse_endpoint_error_known_answer():
    gt = np.zeros((10, 10, 2), np.float32)
    gt[..., 0] = 1.0
    valid = np.ones((10, 10), bool)
    valid[0, 0] = False
    pts = np.array([[2, 3], [5.2, 5.9], [0, 0], [20, 20], [4, 4]], np.float32)
    moved = pts + np.array([[1, 0], [1, 2], [9, 9], [9, 9], [9, 9]], np.float32)
    status = np.array([True, True, True, True, False])
    epe, n = sparse_endpoint_error(SparseFlow(pts, moved, status), gt, valid)
    assert n == 2  # (0, 0) is invalid, (20, 20) outside, (4, 4) not tracked
    assert epe == pytest.approx(1.0)  # errors 0 and 2
    assert math.isnan(sparse_endpoint_error(SparseFlow.empty(), gt, valid)[0])


def test_threads_restored_after_measuring(test_backends, shift_data, monkeypatch):
    import cv2

    cv2.setNumThreads(2)
    seen = []
    original = ZeroFlow.compute

    def spy(self, prev, nxt):
        seen.append(cv2.getNumThreads())
        return original(self, prev, nxt)

    monkeypatch.setattr(ZeroFlow, "compute", spy)
    evaluate_flow(shift_data, "folder", [ZERO], threads=1)
    assert set(seen) == {1}
    assert cv2.getNumThreads() == 2


def test_errors_name_the_problem(test_backends, shift_data, tmp_path):
    with pytest.raises(UnknownNameError, match="expected one of"):
        evaluate_flow(shift_data, "folder", ["no_such_backend"])
    with pytest.raises(ConfigError, match="repeats"):
        evaluate_flow(shift_data, "folder", [ZERO], repeats=0)
    with pytest.raises(ConfigError, match="format"):
        evaluate_flow(shift_data, "davis", [ZERO])
    with pytest.raises(ConfigError, match="Sintel"):
        evaluate_flow(shift_data, "folder", [ZERO], pass_name="final")
    with pytest.raises(ConfigError, match="backends"):
        evaluate_flow(shift_data, "folder", " , ")
    with pytest.raises(SourceError):
        evaluate_flow(tmp_path / "missing", "folder", [ZERO])
    bad = next((shift_data / "shift" / "flow").glob("*.flo"))
    bad.write_bytes(b"not a flo file at all")
    with pytest.raises(FormatError, match="magic"):
        evaluate_flow(shift_data, "folder", [ZERO])


def test_parse_names():
    assert parse_names(" a, b,,a ", "x") == ["a", "b"]
    assert parse_names(None, "x") is None
    assert parse_names(["c", "d"], "x") == ["c", "d"]


def test_real_backends_on_the_synthetic_shift_when_registered(shift_data):
    names = ["farneback", "dis_medium"]  # built-ins (flow/dense.py): a missing one fails here
    assert set(names) <= set(FLOW_BACKENDS.names())
    out = evaluate_flow(shift_data, "folder", names)
    for name in names:
        assert out["summary"][name]["epe"] < 0.5


def test_middlebury_sample_when_available(test_backends):
    from flowavoid.evaluation.data import require_data

    root = require_data("middlebury")
    out = evaluate_flow(root, "middlebury", [ZERO], sequences=["RubberWhale"])
    assert [r["sequence"] for r in out["rows"]] == ["RubberWhale"]
    assert 0.1 < out["rows"][0]["epe"] < 10  # zero flow: the mean true flow length, RubberWhale moves little


def test_sintel_final_pass_when_available(test_backends):
    from flowavoid.evaluation.data import require_data
    from flowavoid.io.datasets import open_flow_dataset

    root = require_data("sintel")
    out = evaluate_flow(root, "sintel", [ZERO], pass_name="final", max_pairs=1)
    assert [r["sequence"] for r in out["rows"]] == ["alley_1/frame_0001"]
    pair = open_flow_dataset(root, "sintel", pass_name="final")[0]
    expected = float(np.hypot(pair.flow[..., 0], pair.flow[..., 1])[pair.valid].mean())
    assert out["rows"][0]["epe"] == pytest.approx(expected, abs=1e-4)  # zero flow: the mean true flow length
