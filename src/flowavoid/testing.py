"""Synthetic inputs with known answers, shared by the tests, the demo and the benchmarks.

Everything here is deterministic given a seed.
"""

from __future__ import annotations

import numpy as np

__all__ = ["textured_image", "shift_image", "warp_backward", "translate_flow", "random_blob_mask", "zoom_sequence"]


def textured_image(height: int, width: int, *, seed: int = 0, scales: tuple[float, ...] = (2.0, 6.0, 18.0),
                   color: bool = True) -> np.ndarray:
    """A band-limited random texture, ``(H, W, 3)`` uint8 BGR (or ``(H, W)`` if ``color=False``).

    Sums Gaussian-blurred noise at several scales, so every pixel has gradient at several
    frequencies (flow methods need texture) and no aliasing when shifted by sub-pixel amounts.
    """
    import cv2

    rng = np.random.default_rng(seed)
    channels = 3 if color else 1
    acc = np.zeros((height, width, channels), np.float32)
    for sigma in scales:
        noise = rng.standard_normal((height, width, channels)).astype(np.float32)
        blurred = cv2.GaussianBlur(noise, (0, 0), sigma)
        if blurred.ndim == 2:
            blurred = blurred[..., None]
        blurred /= blurred.std() + 1e-6
        acc += blurred
    acc -= acc.min()
    acc /= acc.max() + 1e-6
    img = (20 + 215 * acc).astype(np.uint8)
    return img if color else img[..., 0]


def shift_image(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``image`` translated by ``(dx, dy)`` pixels (content moves right/down for positive values).

    The true flow from ``image`` to the result is the constant ``(dx, dy)``.
    """
    import cv2

    h, w = image.shape[:2]
    m = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT101)


def warp_backward(image: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Sample ``image`` at ``x + flow``: if ``flow`` is the flow from frame t to t+1 and ``image`` is
    frame t+1, the result reproduces frame t where nothing is occluded."""
    import cv2

    h, w = flow.shape[:2]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(image, gx + flow[..., 0], gy + flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT101)


def translate_flow(height: int, width: int, dx: float, dy: float) -> np.ndarray:
    """The constant flow ``(dx, dy)``, ``(H, W, 2)`` float32."""
    out = np.empty((height, width, 2), np.float32)
    out[..., 0] = dx
    out[..., 1] = dy
    return out


def random_blob_mask(height: int, width: int, center: tuple[float, float], radius: float, *,
                     seed: int = 0, wobble: float = 0.25) -> np.ndarray:
    """A filled irregular blob, ``(H, W)`` bool, for moving-object masks."""
    import cv2

    rng = np.random.default_rng(seed)
    n = 24
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    radii = radius * (1.0 + wobble * rng.uniform(-1, 1, n))
    pts = np.stack([center[0] + radii * np.cos(angles), center[1] + radii * np.sin(angles)], axis=1)
    mask = np.zeros((height, width), np.uint8)
    cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 1)
    return mask.astype(bool)


def zoom_sequence(texture: np.ndarray, *, size: tuple[int, int] = (320, 240), ttc0_s: float, fps: float,
                  n_frames: int, center: tuple[float, float] | None = None, noise_std: float = 0.0,
                  h264_kbps: float = 0.0, seed: int = 0) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames of a camera approaching a frontal textured plane at constant speed, with exact TTC.

    Frame ``i`` is ``texture`` magnified by ``ttc0_s / (ttc0_s - i / fps)`` about ``center``
    (default: the image centre; texture pixels map 1:1 at frame 0), so consecutive frames are
    related by a pure zoom, a homography by construction.  ``noise_std`` adds Gaussian sensor
    noise (gray levels); ``h264_kbps`` > 0 sends the frames through an H.264 encoder and decoder
    (PyAV).  Returns ``(frames, ttc_s)``: ``(H, W, 3)`` uint8 BGR frames and each frame's exact
    time to contact in seconds (``ttc0_s - i / fps``).
    """
    import cv2

    w, h = size
    if n_frames < 2 or ttc0_s - (n_frames - 1) / fps <= 0:
        raise ValueError(f"zoom_sequence: expected n_frames >= 2 ending before contact, got {n_frames} frames "
                         f"from ttc {ttc0_s} s at {fps} fps")
    th, tw = texture.shape[:2]
    cx, cy = ((w - 1) / 2.0, (h - 1) / 2.0) if center is None else center
    tcx, tcy = (tw - 1) / 2.0, (th - 1) / 2.0
    rng = np.random.default_rng(seed)
    link = None
    if h264_kbps > 0:
        from flowavoid.sim.sensors import H264Link

        link = H264Link(w, h, fps, h264_kbps, gop=max(2, n_frames))
    frames, ttc = [], []
    for i in range(n_frames):
        t = ttc0_s - i / fps
        inv = t / ttc0_s  # texture pixels per image pixel
        m = np.float32([[inv, 0, tcx - inv * cx], [0, inv, tcy - inv * cy]])
        img = cv2.warpAffine(texture, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REFLECT101)
        if noise_std > 0:
            img = np.clip(img + rng.normal(0.0, noise_std, img.shape), 0, 255).astype(np.uint8)
        if link is not None:
            sent = link.transmit(img)
            img = sent if sent is not None else img
        frames.append(np.ascontiguousarray(img))
        ttc.append(t)
    return frames, np.array(ttc)
