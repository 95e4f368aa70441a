"""Small readers shared by the data set layouts and the frame sources (public, internal).

Every layout module (:mod:`flowavoid.io.middlebury`, ``sintel``, ``kitti``, ``cdnet``, ``davis``,
``folder``) and the image-folder frame source use these; none of them reaches into another
module's private names.

Bounded by design: only regular files are read (a FIFO or a device would block), at most
:data:`MAX_FILE_BYTES`, and an image's size is read from its header before it is decoded, so a
small file that declares 20000 x 20000 pixels (a decompression bomb) is refused with
:class:`~flowavoid.errors.FormatError` instead of taking gigabytes.
"""

from __future__ import annotations

import io
import re
import stat
import struct
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import FormatError, SourceError

__all__ = [
    "MAX_IMAGE_PIXELS", "MAX_FILE_BYTES", "natural_key", "read_bytes", "image_header_size",
    "check_image_header", "decode_image", "read_image", "png_is_palette", "read_label_image", "read_binary_mask",
    "check_shape", "require_dir", "list_files", "subdirs",
]

#: Most pixels an image may declare (width x height) before it is decoded: 50 Mpx, six 4K frames.
MAX_IMAGE_PIXELS = 50_000_000
#: Largest file any reader loads into memory (1 GiB).
MAX_FILE_BYTES = 1 << 30

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def image_header_size(data: bytes | np.ndarray) -> tuple[int, int] | None:
    """``(width, height)`` declared by an image file's header, without decoding it; None if unknown.

    Reads PNG, JPEG, BMP and GIF headers directly, other formats through Pillow's lazy open.

    >>> image_header_size(b"\\x89PNG\\r\\n\\x1a\\n" + b"\\x00\\x00\\x00\\rIHDR" + (20000).to_bytes(4, "big") * 2)
    (20000, 20000)
    >>> image_header_size(b"not an image") is None
    True
    """
    head = bytes(data[:65536]) if isinstance(data, np.ndarray) else bytes(data[:65536])
    if head.startswith(_PNG_SIGNATURE) and len(head) >= 24 and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    if head[:2] == b"BM" and len(head) >= 26:
        w, h = struct.unpack("<ii", head[18:26])
        return abs(w), abs(h)
    if head[:4] in (b"GIF8",) and len(head) >= 10:
        return struct.unpack("<HH", head[6:10])
    if head[:2] == b"\xff\xd8":
        return _jpeg_size(head)
    return _pillow_size(bytes(data[: 1 << 20]))


def _jpeg_size(head: bytes) -> tuple[int, int] | None:
    i = 2
    while i + 9 <= len(head):
        if head[i] != 0xFF:
            return None
        marker = head[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = struct.unpack(">H", head[i + 2:i + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", head[i + 5:i + 9])
            return w, h
        i += 2 + length
    return None


def _pillow_size(head: bytes) -> tuple[int, int] | None:
    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(io.BytesIO(head)) as im:
                return tuple(im.size)  # type: ignore[return-value]
    except Image.DecompressionBombError:
        return (1 << 31) - 1, 1
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, struct.error):
        return None


def check_image_header(path: str | Path, data: bytes | np.ndarray, *, max_pixels: int = MAX_IMAGE_PIXELS) -> None:
    """Raise :class:`FormatError` when the header of ``data`` declares more than ``max_pixels``."""
    size = image_header_size(data)
    if size is not None and size[0] * size[1] > max_pixels:
        raise FormatError(f"{path}: declares {size[0]}x{size[1]} pixels; expected at most {max_pixels} "
                          "(refused before decoding)")


def natural_key(name: str) -> tuple[Any, ...]:
    """Sort key that orders embedded numbers by value: ``frame2`` before ``frame10``."""
    parts = re.split(r"(\d+)", name)
    return tuple(int(p) if p.isdigit() else p.lower() for p in parts)


def read_bytes(path: str | Path, *, max_bytes: int = MAX_FILE_BYTES) -> np.ndarray:
    """The bytes of the regular file ``path`` as a uint8 array.

    Raises
    ------
    FormatError
        The file is missing or unreadable, is not a regular file (a FIFO or a device would block
        the read), or is larger than ``max_bytes``.
    """
    p = Path(path)
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise FormatError(f"{p}: is not a regular file (a folder, FIFO or device); expected an image or data file")
        if st.st_size > max_bytes:
            raise FormatError(f"{p}: file of {st.st_size} bytes; expected at most {max_bytes}")
        return np.fromfile(p, np.uint8)
    except OSError as exc:
        raise FormatError(f"{p}: cannot read ({exc.strerror or exc})") from None


def decode_image(data: np.ndarray, flags: int) -> np.ndarray | None:
    """``cv2.imdecode`` that answers None for bytes it cannot decode (it raises on some malformed headers)."""
    import cv2

    if not data.size:
        return None
    try:
        return cv2.imdecode(data, flags)
    except cv2.error:
        return None


def read_image(path: str | Path) -> np.ndarray:
    """Decode an image file as ``(H, W, 3)`` uint8 BGR (gray and 16-bit inputs are converted).

    Raises
    ------
    FormatError
        The file is missing, empty or not a decodable image.
    """
    import cv2

    p = Path(path)
    data = read_bytes(p)
    check_image_header(p, data)
    image = decode_image(data, cv2.IMREAD_COLOR)
    if image is None:
        raise FormatError(f"{p}: cannot decode as an image ({data.size} bytes); expected a PNG/JPEG/BMP file")
    return image


def png_is_palette(data: np.ndarray) -> bool:
    """Whether ``data`` (a file's bytes) is a palette PNG.

    >>> png_is_palette(np.frombuffer(b"\\x89PNG\\r\\n\\x1a\\n" + bytes(17) + b"\\x03", np.uint8))
    True
    """
    # PNG signature (8) + IHDR length (4) + "IHDR" (4) + width, height (8) + bit depth (1): colour
    # type is byte 25; 3 = palette.  cv2 expands palettes to BGR, losing the indices.
    return data.size > 25 and bytes(data[:8]) == b"\x89PNG\r\n\x1a\n" and int(data[25]) == 3


def read_label_image(path: str | Path) -> np.ndarray:
    """Read an annotation image as ``(H, W)`` integer labels, exactly as stored.

    Gray PNG/BMP files give their values; 3-channel files whose channels are equal give one of
    them; palette PNGs (DAVIS 2017 style) give their palette indices.  8-bit files give uint8,
    16-bit gray files uint16.

    Raises
    ------
    FormatError
        The file is missing or undecodable, or is a colour image whose channels differ.
    """
    import cv2

    p = Path(path)
    data = read_bytes(p)
    check_image_header(p, data)
    if png_is_palette(data):
        from PIL import Image  # matplotlib's dependency; cv2 cannot keep palette indices

        with Image.open(p) as im:
            return np.array(im, dtype=np.uint8)
    image = decode_image(data, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise FormatError(f"{p}: cannot decode as an image ({data.size} bytes); expected a label PNG")
    if image.ndim == 3:
        if image.shape[2] == 4:
            image = image[..., :3]
        if image.shape[2] == 3 and not (np.array_equal(image[..., 0], image[..., 1])
                                        and np.array_equal(image[..., 0], image[..., 2])):
            raise FormatError(f"{p}: expected a gray label image, got a colour image whose channels differ")
        image = image[..., 0]
    if image.dtype not in (np.uint8, np.uint16):
        raise FormatError(f"{p}: expected 8- or 16-bit labels, got {image.dtype}")
    return np.ascontiguousarray(image)


def read_binary_mask(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a mask image as ``(H, W)`` bool, True where the stored value is non-zero (white).

    ``shape`` ``(H, W)``, when given, is checked: a mismatch raises :class:`FormatError`.
    """
    labels = read_label_image(path)
    check_shape(path, labels.shape, shape, "mask")
    return labels > 0


def check_shape(path: str | Path, got: tuple[int, ...], expected: tuple[int, int] | None, what: str) -> None:
    """Raise :class:`FormatError` when ``got[:2]`` differs from ``expected`` ``(H, W)``."""
    if expected is not None and tuple(got[:2]) != tuple(expected):
        raise FormatError(f"{path}: {what} is {got[1]}x{got[0]} (WxH) but the frame is "
                          f"{expected[1]}x{expected[0]}; expected matching sizes")


def require_dir(path: str | Path, what: str) -> Path:
    """``path`` as a :class:`Path`; :class:`SourceError` if it is missing or not a folder."""
    p = Path(path).expanduser()
    if not p.exists():
        raise SourceError(f"{what}: {p} does not exist")
    if not p.is_dir():
        raise SourceError(f"{what}: expected a folder, got the file {p}")
    return p


def list_files(folder: Path, suffixes: Sequence[str]) -> list[Path]:
    """Files in ``folder`` whose suffix (case-insensitive) is one of ``suffixes``, naturally sorted."""
    wanted = {s.lower() for s in suffixes}
    return sorted((f for f in folder.iterdir() if f.is_file() and f.suffix.lower() in wanted),
                  key=lambda f: natural_key(f.name))


def subdirs(p: Path) -> list[Path]:
    """The folders directly inside ``p``, naturally sorted."""
    return sorted((d for d in p.iterdir() if d.is_dir()), key=lambda d: natural_key(d.name))
