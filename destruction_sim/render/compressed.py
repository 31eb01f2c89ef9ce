"""Rendered frames as ``sensor_msgs/msg/CompressedImage`` payloads, the image_transport way.

Contract
--------
``encode(img, fmt, quality)`` turns an (H, W, 3) uint8 RGB frame into ``(format, data)``:
``data`` is a complete PNG or JPEG file (Pillow; PNG lossless, JPEG at ``quality`` 1-95,
4:2:0 chroma) and ``format`` the string compressed_image_transport writes for an rgb8 source,
``"rgb8; png compressed bgr8"`` or ``"rgb8; jpeg compressed bgr8"`` (the part after
"compressed" names the channel order cv_bridge decodes into; the file itself is standard
RGB, which is what Foxglove and Pillow read). The same frame and settings give the same
bytes on one machine, so a re-render can be compared with a recording byte for byte.
``decode(format, data)`` reads such a payload back to (H, W, 3) uint8 RGB; ``image_of(msg)``
does it for an ``Image`` (rgb8) or a ``CompressedImage`` message.
"""
from __future__ import annotations

import io

import numpy as np
from PIL import Image

__all__ = ["FORMATS", "encode", "decode", "image_of", "check_format"]

FORMATS = ("png", "jpeg")
_FORMAT_STRING = {"png": "rgb8; png compressed bgr8", "jpeg": "rgb8; jpeg compressed bgr8"}


def check_format(fmt: str, quality: int = 90) -> None:
    """ValueError naming the problem for an unknown format or a quality outside 1-95."""
    if fmt not in FORMATS:
        raise ValueError(f"image format {fmt!r}: must be one of {', '.join(FORMATS)}")
    if not 1 <= int(quality) <= 95:
        raise ValueError(f"jpeg quality {quality}: must be in 1..95")


def encode(img: np.ndarray, fmt: str = "png", quality: int = 90, png_level: int = 1) -> tuple[str, bytes]:
    """(format string, file bytes) of an (H, W, 3) uint8 RGB frame (see module doc)."""
    check_format(fmt, quality)
    a = np.ascontiguousarray(img, dtype=np.uint8)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"frame must be (H, W, 3) uint8, got shape {a.shape}")
    buf = io.BytesIO()
    im = Image.fromarray(a, "RGB")
    if fmt == "png":
        # level 1: ~4x faster than 6 on rendered frames for a few % more bytes
        im.save(buf, "PNG", compress_level=int(png_level))
    else:
        im.save(buf, "JPEG", quality=int(quality), subsampling="4:2:0")
    return _FORMAT_STRING[fmt], buf.getvalue()


def decode(fmt: str, data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a PNG or JPEG payload; ``fmt`` must name png or jpeg."""
    f = fmt.lower()
    if "png" not in f and "jpeg" not in f and "jpg" not in f:
        raise ValueError(f"compressed image format {fmt!r}: neither png nor jpeg")
    try:
        im = Image.open(io.BytesIO(bytes(data)))
        im.load()
    except Exception as e:  # noqa: BLE001 - Pillow raises several types for bad data
        raise ValueError(f"compressed image ({fmt!r}, {len(data)} bytes) does not decode: {e}") from None
    return np.asarray(im.convert("RGB"), dtype=np.uint8)


def image_of(msg) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a ``sensor_msgs/Image`` (rgb8) or ``CompressedImage`` message."""
    if hasattr(msg, "format"):
        return decode(msg.format, bytes(msg.data))
    if msg.encoding != "rgb8" or msg.step != 3 * msg.width:
        raise ValueError(f"Image encoding {msg.encoding!r} step {msg.step}: only packed rgb8 is read here")
    return np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width, 3)
