"""Procedural textures, generated in code so optical flow has something to track.

TinyRenderer samples textures nearest-neighbour without mipmaps, so a texture seen from far
away aliases into flicker that no motion explains.  The scene therefore gives every surface a
chain of pre-filtered levels (:func:`texture_level`) and picks one per body and frame from
its pixel footprint, like a GPU's mipmapping but per body.

Every texture is **tileable** (the noise is filtered in the Fourier domain, so it wraps), band
limited (TinyRenderer samples textures nearest-neighbour without mipmaps, so fine detail
would alias into flicker at a distance), deterministic given its name and seed, and returned
as ``(S, S, 3)`` uint8 BGR.  :func:`texture_file` writes it once to a cache folder as PNG for
``pybullet.loadTexture``.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from flowavoid.errors import ConfigError, ShapeError

__all__ = ["TEXTURES", "make_texture", "texture_file", "texture_level", "texture_level_files", "sky_panorama",
           "texture_cache_dir", "FEATURE_TEXELS", "LOD_LEVELS"]

#: Smallest feature of every generated texture, in texels (blur scale of the finest octave).
FEATURE_TEXELS = 3.0
#: Mip levels made by :func:`texture_level_files`: level ``k`` is blurred so that its finest
#: feature is ``FEATURE_TEXELS * 2**k`` texels of level 0, and stored at ``size / 2**k``.
LOD_LEVELS = 5

_VERSION = 5  # bump when a generator changes, so cached files are regenerated


def _periodic_noise(size: int | tuple[int, int], sigma_px: float, rng: np.random.Generator, channels: int = 1,
                    stretch: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """Gaussian-filtered white noise that wraps at the borders, unit std, ``(H, W, C)`` float32.

    ``size`` is ``S`` (square) or ``(H, W)``.  ``stretch`` (along rows, along columns): a value
    above 1 elongates the blobs along that axis by that factor (bark streaks, grass blades,
    wood grain).
    """
    h, w = (size, size) if isinstance(size, int) else size
    white = rng.standard_normal((channels, h, w))
    fy = np.fft.fftfreq(h)[:, None] * stretch[0]
    fx = np.fft.rfftfreq(w)[None, :] * stretch[1]
    gain = np.exp(-2.0 * (np.pi * sigma_px) ** 2 * (fx**2 + fy**2))
    out = np.fft.irfft2(np.fft.rfft2(white) * gain, s=(h, w)).astype(np.float32)
    out -= out.mean(axis=(1, 2), keepdims=True)
    out /= out.std(axis=(1, 2), keepdims=True) + 1e-9
    return np.moveaxis(out, 0, -1)


def _blur_wrap(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur of an ``(S, S, C)`` image that wraps at the borders; returns uint8."""
    size = img.shape[0]
    f = np.fft.fftfreq(size)
    gain = np.exp(-2.0 * (np.pi * sigma_px) ** 2 * (f[:, None] ** 2 + f[None, :] ** 2))[..., None]
    out = np.real(np.fft.ifft2(np.fft.fft2(img.astype(np.float32), axes=(0, 1)) * gain, axes=(0, 1)))
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def _octaves(size: int | tuple[int, int], rng: np.random.Generator, sigmas: tuple[float, ...], weights: tuple[float, ...],
             channels: int = 1, stretch: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    h, w = (size, size) if isinstance(size, int) else size
    acc = np.zeros((h, w, channels), np.float32)
    for sigma, weight in zip(sigmas, weights):
        acc += weight * _periodic_noise(size, sigma, rng, channels, stretch)
    return acc / (np.sqrt(np.sum(np.square(weights))) + 1e-9)


def _to_bgr(base_bgr: tuple[float, float, float], shade: np.ndarray, color_noise: np.ndarray | None = None,
            *, contrast: float = 0.25, color_contrast: float = 0.06) -> np.ndarray:
    """Colour from a base BGR colour modulated by a luminance field (and a colour field)."""
    base = np.asarray(base_bgr, np.float32)[None, None, :] / 255.0
    lum = 1.0 + contrast * shade
    img = base * lum
    if color_noise is not None:
        img = img + color_contrast * color_noise
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _grass(size: int, rng: np.random.Generator) -> np.ndarray:
    patches = _octaves(size, rng, (48.0, 16.0), (1.0, 0.7))
    tufts = _periodic_noise(size, 3.0, rng)  # isotropic: seen from above, grass has no direction
    shade = 0.85 * patches + 0.5 * tufts
    dry = np.clip(_periodic_noise(size, 30.0, rng) - 0.6, 0.0, None)
    img = _to_bgr((45, 135, 80), shade, _octaves(size, rng, (10.0, 4.0), (1.0, 0.5), channels=3), contrast=0.3)
    tan = np.array([70, 150, 170], np.float32)
    mix = np.clip(dry * 0.9, 0.0, 0.7)
    return np.clip(img * (1 - mix) + tan * mix * (1.0 + 0.25 * shade), 0, 255).astype(np.uint8)


def _bark(size: int, rng: np.random.Generator) -> np.ndarray:
    streaks = _periodic_noise(size, 3.0, rng, stretch=(6.0, 1.0))
    knots = _octaves(size, rng, (20.0, 6.0), (1.0, 0.7))
    cracks = np.clip(-_periodic_noise(size, 3.0, rng, stretch=(5.0, 1.0)) - 0.9, 0.0, None)
    shade = 0.7 * streaks + 0.6 * knots - 1.2 * cracks
    return _to_bgr((45, 75, 105), shade, _octaves(size, rng, (8.0,), (1.0,), channels=3), contrast=0.35,
                   color_contrast=0.025)


def _leaves(size: int, rng: np.random.Generator) -> np.ndarray:
    clumps = _octaves(size, rng, (16.0, 6.0, 3.5), (1.0, 0.8, 0.45))
    return _to_bgr((40, 110, 55), clumps, _octaves(size, rng, (12.0,), (1.0,), channels=3), contrast=0.45,
                   color_contrast=0.08)


def _brick(size: int, rng: np.random.Generator) -> np.ndarray:
    rows, cols = 8, 4  # per tile; tileable because both divide the size evenly
    bh, bw = size // rows, size // cols
    img = np.zeros((size, size, 3), np.float32)
    mortar = np.array([170, 175, 180], np.float32)
    y, x = np.mgrid[0:size, 0:size]
    row = y // bh
    shifted = (x + (row % 2) * (bw // 2)) % size
    col = shifted // bw
    brick_id = row * cols + col
    tints = rng.uniform(0.8, 1.15, (rows * cols, 1)).astype(np.float32)
    base = np.array([50, 70, 165], np.float32)
    img[:] = base * tints[brick_id.ravel()].reshape(size, size, 1)
    in_mortar = ((y % bh) < 5) | ((shifted % bw) < 5)
    img[in_mortar] = mortar
    detail = _octaves(size, rng, (8.0, 3.5), (1.0, 0.5))
    img *= 1.0 + 0.18 * detail
    # Soften the mortar edges so nearest-neighbour sampling does not shimmer.
    return _blur_wrap(img, 1.6)


def _noise(size: int, rng: np.random.Generator) -> np.ndarray:
    color = _octaves(size, rng, (24.0, 8.0, 4.0), (1.0, 0.9, 0.5), channels=3)
    img = 128.0 + 55.0 * color
    return np.clip(img, 0, 255).astype(np.uint8)


def _concrete(size: int, rng: np.random.Generator) -> np.ndarray:
    shade = _octaves(size, rng, (30.0, 9.0, 4.0), (1.0, 0.7, 0.4))
    return _to_bgr((150, 150, 145), shade, None, contrast=0.22)


def _wood(size: int, rng: np.random.Generator) -> np.ndarray:
    planks = 4
    y = np.arange(size)[:, None]
    grain = _periodic_noise(size, 3.0, rng, stretch=(1.0, 8.0))
    tone = rng.uniform(0.85, 1.1, planks).astype(np.float32)[(y * planks) // size]
    shade = 0.8 * grain + 0.6 * _periodic_noise(size, 10.0, rng)
    img = _to_bgr((60, 110, 160), shade, None, contrast=0.25).astype(np.float32) * tone[..., None]
    gap = (y % (size // planks)) < 5
    img[np.broadcast_to(gap, (size, size))] *= 0.5
    return _blur_wrap(img, 1.6)


def _cloth(size: int, rng: np.random.Generator) -> np.ndarray:
    folds = _octaves(size, rng, (20.0, 6.0, 3.5), (1.0, 0.5, 0.35))
    y, x = np.mgrid[0:size, 0:size]
    check = ((((y // 32) + (x // 32)) % 2).astype(np.float32) * 2.0 - 1.0)[..., None]
    return _blur_wrap(_to_bgr((200, 200, 200), 0.7 * folds + 0.5 * check, None, contrast=0.3), 1.6)


def _fur(size: int, rng: np.random.Generator) -> np.ndarray:
    hair = _periodic_noise(size, 3.0, rng, stretch=(3.0, 1.0))
    patches = _periodic_noise(size, 25.0, rng)
    img = _to_bgr((60, 110, 170), 0.6 * hair + 0.3 * patches, None, contrast=0.3).astype(np.float32)
    white = np.clip(patches - 0.5, 0.0, 0.5)[..., 0:1] * 2.0
    img = img * (1 - white) + 230.0 * white
    return _blur_wrap(img, 1.0)


def _ball(size: int, rng: np.random.Generator) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size]
    panels = ((y // (size // 4)) + (x // (size // 4))) % 3
    colors = np.array([[40, 40, 230], [240, 240, 240], [40, 200, 240]], np.float32)
    img = colors[panels]
    img *= 1.0 + 0.15 * _octaves(size, rng, (6.0, 3.5), (1.0, 0.5))
    return _blur_wrap(img, 4.0)


def _kite(size: int, rng: np.random.Generator) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size]
    stripes = ((x + y) // (size // 6)) % 3
    colors = np.array([[30, 30, 220], [30, 210, 240], [200, 80, 30]], np.float32)
    img = colors[stripes] * (1.0 + 0.12 * _octaves(size, rng, (8.0, 3.5), (1.0, 0.5)))
    return _blur_wrap(img, 3.0)


def _skin(size: int, rng: np.random.Generator) -> np.ndarray:
    return _to_bgr((120, 160, 210), _octaves(size, rng, (12.0, 4.0), (1.0, 0.5)), None, contrast=0.18)


def _paint(size: int, rng: np.random.Generator) -> np.ndarray:
    """Painted metal (poles): a bright base with scuffs and rings to track."""
    y = np.arange(size)[:, None]
    rings = np.broadcast_to(((y // (size // 8)) % 2).astype(np.float32) * 2.0 - 1.0, (size, size))[..., None]
    scuffs = _octaves(size, rng, (10.0, 3.5), (1.0, 0.6))
    return _blur_wrap(_to_bgr((60, 160, 220), 0.5 * rings + 0.7 * scuffs, None, contrast=0.3), 2.0)


TEXTURES: dict[str, Callable[[int, np.random.Generator], np.ndarray]] = {
    "grass": _grass,
    "bark": _bark,
    "leaves": _leaves,
    "brick": _brick,
    "noise": _noise,
    "concrete": _concrete,
    "wood": _wood,
    "cloth": _cloth,
    "fur": _fur,
    "ball": _ball,
    "kite": _kite,
    "skin": _skin,
    "paint": _paint,
}
"""Texture generators by name: ``f(size, rng) -> (S, S, 3) uint8 BGR``."""


def make_texture(name: str, *, size: int = 256, seed: int = 0,
                 tint_bgr: tuple[float, float, float] | None = None) -> np.ndarray:
    """The texture ``name`` as ``(size, size, 3)`` uint8 BGR.

    Parameters
    ----------
    name:
        One of :data:`TEXTURES`.
    size:
        Side in texels, a power of two from 16 to 2048.
    seed:
        Variation; the same name, size and seed always give the same texture.
    tint_bgr:
        Optional per-channel multiplier in ``[0, 2]`` (shirts of different colours).
    """
    if name not in TEXTURES:
        raise ConfigError(f"texture: expected one of {', '.join(sorted(TEXTURES))}, got {name!r}")
    if size < 16 or size > 2048 or size & (size - 1):
        raise ShapeError(f"texture size: expected a power of two from 16 to 2048, got {size}")
    digest = int(hashlib.sha256(f"{name}:{seed}".encode()).hexdigest()[:8], 16)
    img = TEXTURES[name](size, np.random.default_rng(digest))
    if tint_bgr is not None:
        tint = np.asarray(tint_bgr, np.float32)
        if tint.shape != (3,) or np.any(tint < 0) or np.any(tint > 2):
            raise ShapeError(f"tint_bgr: expected three multipliers in [0, 2], got {tint_bgr}")
        img = np.clip(img.astype(np.float32) * tint, 0, 255).astype(np.uint8)
    return img


def sky_panorama(width: int = 1024, height: int = 256, *, seed: int = 0) -> np.ndarray:
    """A cylindrical sky panorama, ``(height, width, 3)`` uint8 BGR.

    Columns span azimuth 0 to 360 degrees (wrapping), rows span elevation from
    :data:`SKY_TOP_DEG` (row 0) down to :data:`SKY_BOTTOM_DEG` (last row): a blue gradient
    with soft clouds, brighter haze towards the horizon.  Cached; the array is read-only.
    """
    return _sky_panorama(int(width), int(height), int(seed))


@functools.lru_cache(maxsize=8)
def _sky_panorama(width: int, height: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(int(hashlib.sha256(f"sky:{seed}".encode()).hexdigest()[:8], 16))
    clouds = _octaves((height, width), rng, (30.0, 12.0, 5.0), (1.0, 0.5, 0.25), stretch=(1.0, 2.5))[..., 0]
    elev = np.linspace(SKY_TOP_DEG, SKY_BOTTOM_DEG, height)[:, None]
    t = np.clip(elev / 60.0, 0.0, 1.0)  # 0 at the horizon, 1 high up
    zenith = np.array([205, 135, 70], np.float32)
    horizon = np.array([235, 215, 190], np.float32)
    base = horizon[None, None] * (1 - t[..., None]) + zenith[None, None] * t[..., None]
    cover = np.clip((clouds - 0.2) * 0.9, 0.0, 1.0)[..., None]
    white = np.array([245, 245, 245], np.float32) * (0.9 + 0.1 * clouds[..., None])
    img = base * (1 - cover) + white * cover
    img *= 1.0 + 0.03 * clouds[..., None]
    out = np.clip(img, 0, 255).astype(np.uint8)
    out.flags.writeable = False  # shared between scenes through the cache
    return out


SKY_TOP_DEG = 90.0
SKY_BOTTOM_DEG = -30.0


def texture_cache_dir() -> Path:
    """Folder for generated texture files (``$FLOWAVOID_CACHE/textures`` or the temp folder)."""
    root = os.environ.get("FLOWAVOID_CACHE")
    base = Path(root) / "textures" if root else Path(tempfile.gettempdir()) / "flowavoid-sim-textures"
    return base


def texture_level(image: np.ndarray, level: int) -> np.ndarray:
    """Level ``level`` of a texture's mip chain: low-passed so that its finest feature is
    ``FEATURE_TEXELS * 2**level`` level-0 texels, then stored at ``1 / 2**level`` the size."""
    import cv2

    if level <= 0:
        return image
    sigma = FEATURE_TEXELS * math.sqrt(4.0**level - 1.0)
    blurred = _blur_wrap(image, sigma)
    size = max(image.shape[0] >> level, 4)
    return cv2.resize(blurred, (size, size), interpolation=cv2.INTER_AREA)


def texture_level_files(name: str, *, size: int = 256, seed: int = 0,
                        tint_bgr: tuple[float, float, float] | None = None) -> list[Path]:
    """Paths of the :data:`LOD_LEVELS` levels of a texture (level 0 is :func:`texture_file`)."""
    paths = [texture_file(name, size=size, seed=seed, tint_bgr=tint_bgr)]
    base: np.ndarray | None = None
    for level in range(1, LOD_LEVELS):
        path = paths[0].with_name(paths[0].stem + f"_l{level}.png")
        if not path.exists():
            if base is None:
                base = make_texture(name, size=size, seed=seed, tint_bgr=tint_bgr)
            _write_png(path, texture_level(base, level))
        paths.append(path)
    return paths


def _write_png(path: Path, img: np.ndarray) -> None:
    """Write atomically, so concurrent processes never read half a file."""
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        if not cv2.imwrite(tmp, img):
            raise OSError(f"could not write texture {tmp}")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def texture_file(name: str, *, size: int = 256, seed: int = 0,
                 tint_bgr: tuple[float, float, float] | None = None) -> Path:
    """Path of a PNG holding :func:`make_texture` (written once, atomically, then reused)."""
    tint = "none" if tint_bgr is None else "-".join(f"{v:.3f}" for v in tint_bgr)
    path = texture_cache_dir() / f"{name}_{size}_{seed}_{tint}_v{_VERSION}.png"
    if not path.exists():
        _write_png(path, make_texture(name, size=size, seed=seed, tint_bgr=tint_bgr))
    return path
